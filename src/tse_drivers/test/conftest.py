"""Fixtures of the tse_drivers tests: device-side servers on 127.0.0.1 in their own loop."""
from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from tse_drivers.loop_thread import LoopThread
from tse_drivers.register_server import RegisterServer, RegisterServerSettings
from tse_drivers.registers import load_register_map
from tse_drivers.tag_server import TagServer, TagServerSettings, free_tcp_port
from tse_drivers.tag_table import load_tag_table


@pytest.fixture
def io_loop() -> Iterator[LoopThread]:
    lt = LoopThread('test_devices')
    lt.start()
    yield lt
    lt.stop()


@pytest.fixture(scope='session')
def tag_table():
    return load_tag_table()


@pytest.fixture(scope='session')
def register_map():
    return load_register_map()


def nominal_values(table) -> dict[str, float]:
    """Plausible engineering values for every tag (mid-range)."""
    return {t.topic: 0.5 * (t.valid.low + t.valid.high) for t in table.tags}


class PlcDevice:
    """A TagServer fed at 10 Hz from a dict the test may change (values or None = skip)."""

    def __init__(self, loop: LoopThread, table, settings: TagServerSettings,
                 setpoint: float = 140.0) -> None:
        self.loop = loop
        self.table = table
        self.settings = settings
        self.server = TagServer(table, settings)
        self.values = nominal_values(table)
        self.frozen: set[str] = set()
        self.setpoint = setpoint
        self._feed = None

    @property
    def url(self) -> str:
        return self.server.url

    def start(self) -> None:
        cmd = self.table.commands[0].topic
        self.loop.submit(self.server.start({**self.values, cmd: self.setpoint})).result(30)
        self._feed = self.loop.submit(self._run())

    async def _run(self) -> None:
        while True:
            values = {k: v for k, v in self.values.items() if k not in self.frozen}
            if self.server.running:
                await self.server.write_values(values)
            await asyncio.sleep(0.1)

    def call(self, coro):
        return self.loop.submit(coro).result(10)

    def stop(self) -> None:
        if self._feed is not None:
            self._feed.cancel()
            self._feed = None
        self.loop.submit(self.server.stop()).result(10)

    def restart(self, setpoint: float | None = None) -> None:
        """A new server process in effect: new address space, set-point reset."""
        self.stop()
        if setpoint is not None:
            self.setpoint = setpoint
        self.server = TagServer(self.table, self.settings)
        self.start()


@pytest.fixture(scope='module')
def module_loop() -> Iterator[LoopThread]:
    lt = LoopThread('test_devices_module')
    lt.start()
    yield lt
    lt.stop()


@pytest.fixture(scope='module')
def shared_plc(module_loop, tag_table) -> Iterator[PlcDevice]:
    """One PLC server for the tests of a module that leave it as they found it."""
    dev = PlcDevice(module_loop, tag_table, TagServerSettings(port=free_tcp_port()), 139.0)
    dev.start()
    yield dev
    dev.stop()


@pytest.fixture
def plc_device(io_loop, tag_table) -> Iterator[Callable[..., PlcDevice]]:
    made: list[PlcDevice] = []

    def make(**kwargs) -> PlcDevice:
        setpoint = kwargs.pop('setpoint', 140.0)
        values = kwargs.pop('values', {})
        settings = TagServerSettings(port=kwargs.pop('port', free_tcp_port()), **kwargs)
        dev = PlcDevice(io_loop, tag_table, settings, setpoint)
        dev.values.update(values)
        dev.start()
        made.append(dev)
        return dev

    yield make
    for dev in made:
        try:
            dev.stop()
        except Exception:
            pass


@pytest.fixture
def feeder_device(io_loop, register_map) -> Iterator[Callable[..., RegisterServer]]:
    made: list[RegisterServer] = []

    def make(settings: RegisterServerSettings | None = None, setpoint: float = 6.0,
             actual: float = 6.0) -> RegisterServer:
        s = settings or RegisterServerSettings(transport='tcp', port=free_tcp_port())
        srv = RegisterServer(register_map, s)
        srv.set_field('setpoint', setpoint)
        srv.set_field('actual_feed_rate', actual)
        srv.set_field('status', {'running': True, 'remote': True})
        io_loop.submit(srv.start()).result(30)
        made.append(srv)
        return srv

    yield make
    for srv in made:
        try:
            io_loop.submit(srv.stop()).result(10)
        except Exception:
            pass


class DeviceSampler:
    """Reads a device value (what the actuator received) from a thread every ``period_s``.

    Each sample is ``(t_before, value, t_after)`` (monotonic s around the read), so that a
    rate computed between two samples never undercounts the time on a starved thread.
    ``action`` (e.g. the controller's command) runs before each read.
    """

    def __init__(self, read: Callable[[], float | None], period_s: float = 0.01,
                 action: Callable[[], object] | None = None) -> None:
        self._read = read
        self._period_s = period_s
        self._action = action
        self._lock = threading.Lock()
        self._samples: list[tuple[float, float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='device_sampler', daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._action is not None:
                self._action()
            t0 = time.monotonic()
            v = self._read()
            t1 = time.monotonic()
            if v is not None:
                with self._lock:
                    self._samples.append((t0, float(v), t1))
            self._stop.wait(self._period_s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def arrays(self, since: float = -np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t_before, value, t_after)`` of the samples read after ``since``."""
        with self._lock:
            rows = [r for r in self._samples if r[0] >= since]
        a = np.array(rows, dtype=float).reshape(-1, 3)
        return a[:, 0], a[:, 1], a[:, 2]

    def last(self) -> float | None:
        with self._lock:
            return self._samples[-1][1] if self._samples else None


def assert_rate_limited(t0: np.ndarray, y: np.ndarray, t1: np.ndarray, rate_per_s: float,
                        slack: float, window_s: float = 2.0) -> float:
    """Every pair of samples moved at most ``rate_per_s`` times the time between them (from
    before the first read to after the second) plus ``slack``; returns the fastest mean rate
    seen over ``window_s`` or more, units per s (a write's step also integrates the time
    before the window: up to one command period more)."""
    worst = 0.0
    for i in range(len(y) - 1):
        dy = np.abs(y[i + 1:] - y[i])
        dt = t1[i + 1:] - t0[i]
        assert np.all(dy <= rate_per_s * dt + slack + 1e-6), (
            f'from t={t0[i]:.3f}: moved {dy.max():g} in {dt[np.argmax(dy)]:.3f} s')
        long = dt >= window_s
        if np.any(long):
            worst = max(worst, float(np.max(dy[long] / dt[long])))
    return worst


@pytest.fixture
def device_sampler() -> Iterator[Callable[..., DeviceSampler]]:
    made: list[DeviceSampler] = []

    def make(read: Callable[[], float | None], period_s: float = 0.01,
             action: Callable[[], object] | None = None) -> DeviceSampler:
        s = DeviceSampler(read, period_s, action)
        made.append(s)
        return s

    yield make
    for s in made:
        s.stop()


@pytest.fixture
def rate_limited() -> Callable[..., float]:
    """:func:`assert_rate_limited` for the tests (conftest is not importable by name)."""
    return assert_rate_limited
