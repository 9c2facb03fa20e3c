"""The virtual ZSK-25 PLC: an OPC UA server on 127.0.0.1 carrying the simulated plant's tags.

:class:`VirtualPlc` exposes the address space of the bridge's tag table
(``tse_drivers/config/plc_tags.yaml``) through :class:`tse_drivers.tag_server.TagServer`,
writes every plant sample into it (scaled into each tag's raw PLC type, source timestamp =
wall-clock time of the sample) and returns the screw-speed set-point last written by a client.
A measurement the plant does not deliver (None: sensor dropout) is written with a Bad status.

Faults for the bridge's tests (:meth:`VirtualPlc.set_fault`), applied to a set of topics
(default all) for a number of samples (0 = until cleared):

- ``bad_status``: status BadSensorFailure, no value;
- ``nan``: NaN with a Good status (floating-point tags; integer tags cannot hold NaN and get
  ``out_of_range`` instead);
- ``out_of_range``: a value far above the tag's plausibility range;
- ``no_timestamp``: no source timestamp;
- ``old_timestamp``: a source timestamp 10 s in the past;
- ``freeze``: the tags are not updated (the bridge must report them stale).
"""
from __future__ import annotations

import threading
from collections.abc import Iterable, Mapping
from datetime import datetime, timedelta, timezone

from tse_drivers.tag_server import TagServer, TagServerSettings
from tse_drivers.tag_table import DATA_TYPES, TagTable

__all__ = ['OPCUA_FAULTS', 'VirtualPlc']

OPCUA_FAULTS = ('none', 'bad_status', 'nan', 'out_of_range', 'no_timestamp', 'old_timestamp',
                'freeze')

_BAD_SENSOR_FAILURE = 0x808C0000
_BAD_NO_COMMUNICATION = 0x80310000


class VirtualPlc:
    """OPC UA face of the simulated extruder (coroutines run on one event loop).

    Parameters
    ----------
    table : TagTable
        The PLC's tags (the bridge's table).
    settings : TagServerSettings
        Port, security, users.
    """

    def __init__(self, table: TagTable, settings: TagServerSettings) -> None:
        self.table = table
        self.server = TagServer(table, settings)
        self._lock = threading.Lock()
        self._fault = 'none'
        self._fault_topics: frozenset[str] = frozenset()
        self._fault_left = 0
        self.faulted_samples = 0
        self._last_setpoints: dict[str, float] = {}

    @property
    def url(self) -> str:
        return self.server.url

    @property
    def running(self) -> bool:
        return self.server.running

    async def start(self, setpoints: Mapping[str, float],
                    measurements: Mapping[str, float | None]) -> None:
        """Listen, with the command tags at ``setpoints`` and the tags at ``measurements``."""
        self._last_setpoints = dict(setpoints)
        initial = {k: v for k, v in {**measurements, **setpoints}.items() if v is not None}
        await self.server.start(initial)
        await self.publish(measurements)

    async def stop(self) -> None:
        await self.server.stop()

    def set_fault(self, mode: str, topics: Iterable[str] = (), count: int = 0) -> None:
        """Inject ``mode`` into ``topics`` (empty = all tags) for ``count`` samples (0 = on)."""
        if mode not in OPCUA_FAULTS:
            raise ValueError(f'OPC UA fault {mode!r} not one of {OPCUA_FAULTS}')
        topics = frozenset(topics)
        unknown = topics - set(self.table.topics)
        if unknown:
            raise ValueError(f'fault topics {sorted(unknown)} are not tags of the PLC')
        if count < 0:
            raise ValueError(f'fault count must be >= 0, got {count}')
        with self._lock:
            self._fault = mode
            self._fault_topics = topics or frozenset(self.table.topics)
            self._fault_left = int(count)

    @property
    def fault(self) -> str:
        with self._lock:
            return self._fault

    def _take_fault(self) -> tuple[str, frozenset[str]]:
        with self._lock:
            mode, topics = self._fault, self._fault_topics
            if mode != 'none':
                self.faulted_samples += 1
                if self._fault_left > 0:
                    self._fault_left -= 1
                    if self._fault_left == 0:
                        self._fault = 'none'
            return mode, topics

    async def publish(self, values: Mapping[str, float | None]) -> None:
        """Write one plant sample (topics of the table; others are ignored)."""
        if not self.server.started:
            return
        mode, faulted = self._take_fault()
        now = datetime.now(timezone.utc)
        for tag in self.table.tags:
            if tag.topic not in values:
                continue
            v = values[tag.topic]
            if tag.topic in faulted and mode != 'none':
                if mode == 'freeze':
                    continue
                if mode == 'bad_status':
                    await self.server.write_raw(tag.topic, None, _BAD_SENSOR_FAILURE, now)
                    continue
                if mode == 'nan' and DATA_TYPES[tag.data_type] is None:
                    await self.server.write_raw(tag.topic, float('nan'), 0, now)
                    continue
                if mode in ('nan', 'out_of_range'):
                    span = tag.valid.high - tag.valid.low
                    await self.server.write_value(tag.topic, tag.valid.high + 10.0 * span, 0,
                                                  now)
                    continue
                if mode == 'no_timestamp' and v is not None:
                    await self.server.write_value(tag.topic, v, 0, None)
                    continue
                if mode == 'old_timestamp' and v is not None:
                    await self.server.write_value(tag.topic, v, 0, now - timedelta(seconds=10))
                    continue
            if v is None:
                await self.server.write_raw(tag.topic, None, _BAD_NO_COMMUNICATION, now)
            else:
                await self.server.write_value(tag.topic, v, 0, now)

    def setpoint(self, topic: str) -> float:
        """The command tag's value as last written by a client (previous one if unreadable)."""
        if self.server.started:
            v = self.server.read_command(topic)
            if v is not None:
                self._last_setpoints[topic] = v
        return self._last_setpoints[topic]
