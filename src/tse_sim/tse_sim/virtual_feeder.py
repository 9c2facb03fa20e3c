"""The virtual K-Tron-like loss-in-weight feeder: Modbus TCP and/or RTU over a serial pty.

:class:`VirtualFeeder` serves the bridge's register map
(``tse_drivers/config/feeder_registers.yaml``) through one
:class:`tse_drivers.register_server.RegisterServer` per transport; all of them share one
feeder state: a set-point written on any of them is the feeder's set-point, and every plant
sample updates the actual feed rate, the motor speed (% of the maximum rate), the status word
(running, remote, alarm, gravimetric) and the alarm word (interlock when the drive tripped,
deviation when the actual rate stays far from the set-point).  A feed rate the plant does not
deliver (sensor dropout) is served as NaN.  Modbus faults (exception responses, CRC errors on
RTU, no response, NaN values) are injected on every transport at once.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

from tse_drivers.register_server import RegisterServer, RegisterServerSettings
from tse_drivers.registers import RegisterMap

__all__ = ['VirtualFeeder']


class VirtualFeeder:
    """Modbus face of the simulated feeder (coroutines run on one event loop).

    Parameters
    ----------
    rmap : RegisterMap
        The feeder's registers.
    servers : sequence of RegisterServerSettings
        One entry per transport to serve (TCP, RTU or both).
    setpoint_kg_h : float
        Initial set-point, kg/h.
    max_rate_kg_h : float
        Feed rate at 100 % motor speed, kg/h (> 0).
    deviation_kg_h, deviation_time_s : float
        The deviation alarm comes on when |actual - set-point| exceeds this for this long.
    """

    def __init__(self, rmap: RegisterMap, servers: Sequence[RegisterServerSettings],
                 setpoint_kg_h: float, max_rate_kg_h: float = 20.0,
                 deviation_kg_h: float = 0.5, deviation_time_s: float = 30.0) -> None:
        if not max_rate_kg_h > 0.0:
            raise ValueError(f'max_rate_kg_h must be > 0, got {max_rate_kg_h}')
        if rmap.command is None:
            raise ValueError('the register map has no command (set-point) field')
        missing = {'actual_feed_rate', 'motor_speed', 'status', 'alarms'} - {
            f.name for f in rmap.fields}
        if missing:
            raise ValueError(f'the register map lacks the feeder field(s) {sorted(missing)}')
        self.rmap = rmap
        self._sp_field = rmap.command.field.name
        self.servers = [RegisterServer(rmap, s, on_write=self._on_write) for s in servers]
        self._setpoint = float(setpoint_kg_h)
        self.max_rate_kg_h = float(max_rate_kg_h)
        self.deviation_kg_h = float(deviation_kg_h)
        self.deviation_time_s = float(deviation_time_s)
        self._deviating_since: float | None = None
        self.writes = 0
        for srv in self.servers:
            srv.set_field(self._sp_field, self._setpoint)

    def _on_write(self, name: str, value: object) -> None:
        if name != self._sp_field or not isinstance(value, float) or not math.isfinite(value):
            return
        self.writes += 1
        self._setpoint = value
        for srv in self.servers:
            srv.set_field(self._sp_field, value)

    @property
    def setpoint(self) -> float:
        """The set-point last written by a client (kg/h)."""
        return self._setpoint

    async def start(self) -> None:
        for srv in self.servers:
            await srv.start()

    async def stop(self) -> None:
        for srv in self.servers:
            await srv.stop()

    def update(self, feed_rate_kg_h: float | None, drive_tripped: bool, time_s: float) -> None:
        """Load one plant sample into every server's registers."""
        sp = self._setpoint
        if feed_rate_kg_h is None:
            actual = math.nan
        else:
            actual = float(feed_rate_kg_h)
        if math.isfinite(actual) and abs(actual - sp) > self.deviation_kg_h:
            if self._deviating_since is None:
                self._deviating_since = time_s
        else:
            self._deviating_since = None
        deviation = (self._deviating_since is not None
                     and time_s - self._deviating_since >= self.deviation_time_s)
        alarms = {'drive_fault': False, 'low_level': False, 'deviation': deviation,
                  'interlock': bool(drive_tripped)}
        running = math.isfinite(actual) and actual > 0.01
        status = {'running': running, 'remote': True, 'alarm': any(alarms.values()),
                  'gravimetric': True}
        speed = 0.0 if not math.isfinite(actual) else min(max(
            100.0 * actual / self.max_rate_kg_h, 0.0), 110.0)
        for srv in self.servers:
            srv.set_field('actual_feed_rate', actual)
            srv.set_field('motor_speed', speed)
            srv.set_field('status', status)
            srv.set_field('alarms', alarms)

    def set_fault(self, mode: str, count: int = 0, exception_code: int = 4) -> None:
        """Inject a Modbus fault on every transport (``crc`` only where it applies: RTU)."""
        applied = False
        for srv in self.servers:
            if mode == 'crc' and srv.settings.transport != 'rtu':
                continue
            srv.set_fault(mode, count, exception_code)
            applied = True
        if not applied:
            raise ValueError(f'fault {mode!r} applies to no transport served '
                             f'({[s.settings.transport for s in self.servers]})')
