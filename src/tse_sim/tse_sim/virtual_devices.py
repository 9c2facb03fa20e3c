"""The simulated extruder behind real protocols: plant core + virtual PLC + virtual feeder.

:class:`VirtualDevices` runs :class:`tse_sim.plant.ExtruderPlant` (the same plant core as the
direct simulator) in its own asyncio thread, one step of ``dt_s`` of simulated time every
``dt_s / real_time_factor`` of wall time.  Each step reads the screw-speed set-point from the
virtual PLC's command tag and the feed-rate set-point from the virtual feeder's register, steps
the plant, writes every measurement into the PLC's tags and the feeder's registers, and hands
a :class:`StepRecord` to ``on_step`` (the ROS node publishes ``/clock`` from it).  Devices and
plant therefore keep running whatever a ROS executor does, like real ones.  No rclpy here.
"""
from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from tse_drivers.loop_thread import LoopThread
from tse_drivers.register_server import RegisterServerSettings
from tse_drivers.registers import load_register_map
from tse_drivers.tag_server import TagServerSettings
from tse_drivers.tag_table import load_tag_table
from tse_sim.plant import Commands, ExtruderPlant, measurement_topics
from tse_sim.profile import load_profile
from tse_sim.virtual_feeder import VirtualFeeder
from tse_sim.virtual_plc import VirtualPlc

__all__ = ['VirtualDevicesSettings', 'StepRecord', 'VirtualDevices']


@dataclass(frozen=True)
class VirtualDevicesSettings:
    """What to simulate and which devices to serve.

    Parameters
    ----------
    profile : str
        Plant profile name or path (``thesis_ch6``).
    seed : int
        Seed of the plant's random sources (>= 0).
    dt_s : float
        Plant step = sensor sample time, s (0.1 s = 10 Hz).
    real_time_factor : float
        Simulated seconds per wall second (> 0).
    noise : bool
        Plant noise and disturbances on.
    opcua : TagServerSettings, optional
        The virtual PLC's server (None: no PLC).
    modbus : tuple of RegisterServerSettings
        The virtual feeder's transports (empty: no feeder).
    tag_table, register_map : str
        The bridge's tag table and register map (names or paths).
    """

    profile: str = 'thesis_ch6'
    seed: int = 0
    dt_s: float = 0.1
    real_time_factor: float = 1.0
    noise: bool = True
    opcua: TagServerSettings | None = None
    modbus: tuple[RegisterServerSettings, ...] = ()
    tag_table: str = 'plc_tags'
    register_map: str = 'feeder_registers'

    def __post_init__(self) -> None:
        if not (math.isfinite(self.real_time_factor) and 0.0 < self.real_time_factor <= 1000.0):
            raise ValueError(f'real_time_factor must be in (0, 1000], got {self.real_time_factor}')
        if self.seed < 0:
            raise ValueError(f'seed must be >= 0, got {self.seed}')


@dataclass(frozen=True)
class StepRecord:
    """One plant step as the devices saw it.

    Attributes
    ----------
    sim_time_s : float
        Plant time after the step, s.
    wall_time : float
        POSIX time of the step, s.
    topics : dict
        Measurement topic -> value (None: not delivered).
    setpoints : dict
        Command topic -> set-point read from the device this step.
    applied : Commands
        The commands the plant's actuators follow after the step.
    drive_tripped : bool
        Drive trip state.
    """

    sim_time_s: float
    wall_time: float
    topics: dict[str, float | None]
    setpoints: dict[str, float]
    applied: Commands
    drive_tripped: bool


class VirtualDevices:
    """Plant + virtual PLC + virtual feeder in one I/O thread (see the module docstring).

    Parameters
    ----------
    settings : VirtualDevicesSettings
        The set-up.
    on_step : callable, optional
        ``on_step(StepRecord)`` after every plant step (I/O thread).
    """

    def __init__(self, settings: VirtualDevicesSettings,
                 on_step: Callable[[StepRecord], None] | None = None) -> None:
        self.settings = settings
        self._on_step = on_step
        self.plant = ExtruderPlant(load_profile(settings.profile), settings.seed,
                                   dt_s=settings.dt_s, noise=settings.noise)
        self.table = load_tag_table(settings.tag_table)
        self.rmap = load_register_map(settings.register_map)
        if not self.table.commands or self.rmap.command is None:
            raise ValueError('the tag table needs a command tag and the register map a command')
        self.speed_topic = self.table.commands[0].topic
        self.feed_topic = self.rmap.command.topic
        held = self.plant.held_commands
        self.plc = VirtualPlc(self.table, settings.opcua) if settings.opcua else None
        self.feeder = (VirtualFeeder(self.rmap, settings.modbus, held.feed_rate_kg_h,
                                     max_rate_kg_h=self.plant.profile.feeder.feed_range_kg_h[1])
                       if settings.modbus else None)
        self._speed_sp = held.screw_speed_rpm
        self._lock = threading.Lock()
        self._last: StepRecord | None = None
        self.steps = 0
        self.overruns = 0
        self._thread = LoopThread('virtual_devices')
        self._run_task: Any = None
        self._stopped = False
        self._initial = measurement_topics(self.plant.reset())

    # -- life cycle ----------------------------------------------------------------------
    def start(self, timeout_s: float = 30.0) -> None:
        """Start the servers (raises when one cannot listen) and the plant loop."""
        self._thread.start()
        try:
            self._thread.submit(self._start_servers()).result(timeout=timeout_s)
        except Exception:
            self.stop()
            raise
        self._run_task = self._thread.submit(self._run())

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the plant loop and the servers."""
        if self._stopped:
            return
        self._stopped = True
        if self._run_task is not None:
            self._run_task.cancel()
        try:
            self._thread.submit(self._stop_servers()).result(timeout=timeout_s)
        except Exception:  # the loop may be gone already
            pass
        self._thread.stop(timeout_s)

    async def _start_servers(self) -> None:
        if self.plc is not None:
            await self.plc.start({self.speed_topic: self._speed_sp}, self._initial)
        if self.feeder is not None:
            await self.feeder.start()
            self.feeder.update(self._initial.get('feeder/feed_rate'), False, 0.0)

    async def _stop_servers(self) -> None:
        if self.plc is not None:
            await self.plc.stop()
        if self.feeder is not None:
            await self.feeder.stop()

    def stop_opcua(self, timeout_s: float = 5.0) -> None:
        """Take the PLC off the network: the listening socket and every client connection
        close (clients lose their sessions); the plant and the PLC's values keep going."""
        if self.plc is not None:
            self._thread.submit(self.plc.server.pause_network()).result(timeout=timeout_s)

    def start_opcua(self, timeout_s: float = 10.0) -> None:
        """Put the PLC back on the network (same port) after :meth:`stop_opcua`."""
        if self.plc is not None:
            self._thread.submit(self.plc.server.resume_network()).result(timeout=timeout_s)

    # -- faults (any thread) -----------------------------------------------------------------
    def inject(self, event: Any, timeout_s: float = 5.0) -> None:
        """Apply a plant event (:mod:`tse_sim.events`) on the plant's own thread."""
        async def _apply() -> None:
            self.plant.inject(event)
        self._thread.submit(_apply()).result(timeout=timeout_s)

    def set_opcua_fault(self, mode: str, topics: Iterable[str] = (), count: int = 0) -> None:
        if self.plc is None:
            raise ValueError('no virtual PLC is served')
        self.plc.set_fault(mode, topics, count)

    def set_modbus_fault(self, mode: str, count: int = 0, exception_code: int = 4) -> None:
        if self.feeder is None:
            raise ValueError('no virtual feeder is served')
        self.feeder.set_fault(mode, count, exception_code)

    # -- state ---------------------------------------------------------------------------------
    @property
    def last(self) -> StepRecord | None:
        with self._lock:
            return self._last

    def snapshot(self) -> dict[str, Any]:
        last = self.last
        return {
            'sim_time_s': None if last is None else last.sim_time_s, 'steps': self.steps,
            'overruns': self.overruns,
            'opcua': ('off' if self.plc is None else
                      f'{"up" if self.plc.running else "down"} {self.plc.url}'),
            'opcua_fault': 'n/a' if self.plc is None else self.plc.fault,
            'modbus': 'off' if self.feeder is None else ', '.join(
                _where(s.settings) for s in self.feeder.servers),
            'modbus_fault': 'n/a' if self.feeder is None else self.feeder.servers[0].fault,
            'speed_setpoint_rpm': self._speed_sp,
            'feed_setpoint_kg_h': None if self.feeder is None else self.feeder.setpoint,
            'drive_tripped': self.plant.drive_tripped,
            **{f'plant_{k}': v for k, v in self.plant.counters.items()},
        }

    # -- plant loop ------------------------------------------------------------------------------
    async def _run(self) -> None:
        period = self.settings.dt_s / self.settings.real_time_factor
        t_next = time.monotonic()
        while True:
            t_next += period
            delay = t_next - time.monotonic()
            if delay < -period:
                self.overruns += 1
                t_next = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))
            rec = self._step()
            if self.plc is not None:
                await self.plc.publish(rec.topics)
            if self._on_step is not None:
                self._on_step(rec)

    def _step(self) -> StepRecord:
        if self.plc is not None:
            self._speed_sp = self.plc.setpoint(self.speed_topic)
        feed_sp = self.feeder.setpoint if self.feeder is not None else \
            self.plant.held_commands.feed_rate_kg_h
        m = self.plant.step(Commands(self._speed_sp, feed_sp))
        topics = measurement_topics(m)
        if self.feeder is not None:
            self.feeder.update(topics.get('feeder/feed_rate'), m.drive_tripped, m.time_s)
        rec = StepRecord(m.time_s, time.time(), topics,
                         {self.speed_topic: self._speed_sp, self.feed_topic: feed_sp},
                         self.plant.held_commands, m.drive_tripped)
        with self._lock:
            self._last = rec
        self.steps += 1
        return rec


def _where(s: RegisterServerSettings) -> str:
    return f'tcp {s.host}:{s.port}' if s.transport == 'tcp' else f'rtu {s.serial_port}'
