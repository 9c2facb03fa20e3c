"""Fixtures of the tse_drivers tests: device-side servers on 127.0.0.1 in their own loop."""
from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator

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
