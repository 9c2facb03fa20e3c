"""A Modbus server serving a register map (the device side of the feeder bridge).

Used by the virtual feeder of ``tse_sim`` and by the bridge's tests.  It serves one device
(the map's ``device_id``) over Modbus TCP on ``127.0.0.1`` or Modbus RTU on a serial port
(a pty made with socat in the tests), built on pymodbus's ``SimDevice`` with an access
``action``: reads are answered from a register image that the owner updates with
:meth:`RegisterServer.set_field`, writes outside the map's ``rw`` fields are refused with
ILLEGAL_DATA_ADDRESS, and accepted writes are reported to ``on_write``.

Fault injection (:meth:`RegisterServer.set_fault`) for the bridge's tests:

- ``exception``: answer with a Modbus exception response (code 4 = server device failure,
  6 = server device busy, ...);
- ``crc``: RTU only, flip the CRC of the response;
- ``no_response``: stay silent (the client times out);
- ``nan``: answer with NaN in every float32 field (a value the bridge must reject).

each for the next ``count`` responses (0 = until cleared).
"""
from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from tse_drivers.interface import DriverConfigError
from tse_drivers.registers import RegisterMap

__all__ = ['RegisterServerSettings', 'RegisterServer', 'FAULT_MODES']

FAULT_MODES = ('none', 'exception', 'crc', 'no_response', 'nan')


@dataclass(frozen=True)
class RegisterServerSettings:
    """Where the server listens.

    Parameters
    ----------
    transport : {'tcp', 'rtu'}
        Modbus TCP or RTU over a serial port.
    host, port : str, int
        TCP listen address (loopback) and port.
    serial_port : str
        Serial device path (RTU).
    baudrate, parity, stopbits : int, str, int
        Serial character format (8 data bits).
    """

    transport: str = 'tcp'
    host: str = '127.0.0.1'
    port: int = 5020
    serial_port: str = ''
    baudrate: int = 19200
    parity: str = 'E'
    stopbits: int = 1

    def __post_init__(self) -> None:
        if self.transport not in ('tcp', 'rtu'):
            raise DriverConfigError(f"transport must be 'tcp' or 'rtu', got {self.transport!r}")
        if self.transport == 'rtu' and not self.serial_port:
            raise DriverConfigError('rtu transport needs serial_port')
        if self.transport == 'tcp' and not 1 <= self.port <= 65535:
            raise DriverConfigError(f'port must be in 1..65535, got {self.port}')


class RegisterServer:
    """The Modbus server of a register map (run :meth:`start` on an event loop).

    Parameters
    ----------
    rmap : RegisterMap
        Fields to serve.
    settings : RegisterServerSettings
        Transport.
    on_write : callable, optional
        ``on_write(field_name, value)`` after a client wrote a field (event-loop thread).
    """

    def __init__(self, rmap: RegisterMap, settings: RegisterServerSettings,
                 on_write: Callable[[str, Any], None] | None = None) -> None:
        self.rmap = rmap
        self.settings = settings
        self._on_write = on_write
        size = max(f.address + f.count for f in rmap.fields)
        self._image = [0] * size
        self._lock = threading.Lock()
        self._fault = 'none'
        self._fault_left = 0
        self._exception_code = 4
        self.fault_count = 0
        self.requests = 0
        self._server: Any = None
        self._task: Any = None
        #: Optional observer ``on_request(function_code, address, count, is_write)``, called
        #: as each request is served (event-loop thread), e.g. to time-stamp reads.
        self.on_request: Callable[[int, int, int, bool], None] | None = None

    # -- register image (any thread) ---------------------------------------------------------
    def set_field(self, name: str, value: float | Mapping[str, bool]) -> None:
        """Encode an engineering value (or bit states) into the image."""
        f = self.rmap.field(name)
        regs = f.encode(value)
        with self._lock:
            self._image[f.address:f.address + f.count] = regs

    def get_field(self, name: str) -> float | dict[str, bool]:
        """Decode a field from the image (the set-point as last written by a client)."""
        f = self.rmap.field(name)
        with self._lock:
            regs = self._image[f.address:f.address + f.count]
        return f.decode(regs)

    def set_fault(self, mode: str, count: int = 0, exception_code: int = 4) -> None:
        """Inject ``mode`` into the next ``count`` responses (0 = until set to 'none')."""
        if mode not in FAULT_MODES:
            raise ValueError(f'fault mode {mode!r} not one of {FAULT_MODES}')
        if mode == 'crc' and self.settings.transport != 'rtu':
            raise ValueError("fault 'crc' needs the rtu transport (TCP frames carry no CRC)")
        if not 1 <= exception_code <= 255:
            raise ValueError(f'exception_code must be in 1..255, got {exception_code}')
        with self._lock:
            self._fault = mode
            self._fault_left = int(count)
            self._exception_code = int(exception_code)

    @property
    def fault(self) -> str:
        with self._lock:
            return self._fault

    def _take_fault(self, modes: tuple[str, ...]) -> str | None:
        with self._lock:
            if self._fault not in modes:
                return None
            mode = self._fault
            self.fault_count += 1
            if self._fault_left > 0:
                self._fault_left -= 1
                if self._fault_left == 0:
                    self._fault = 'none'
            return mode

    # -- pymodbus hooks ------------------------------------------------------------------------
    async def _action(self, function_code: int, start_address: int, address: int, count: int,
                      current_registers: list[int], set_values: list[int] | None) -> Any:
        from pymodbus.constants import ExcCodes
        self.requests += 1
        if self.on_request is not None:
            self.on_request(function_code, address, count, set_values is not None)
        if self._take_fault(('exception',)):
            return ExcCodes(self._exception_code)
        off = address - start_address
        if set_values is not None:
            written = set(range(address, address + count))
            allowed = set()
            touched = []
            for f in self.rmap.fields:
                span = set(range(f.address, f.address + f.count))
                if span & written:
                    if f.access != 'rw' or not span <= written:
                        return ExcCodes.ILLEGAL_ADDRESS
                    allowed |= span
                    touched.append(f)
            if written - allowed:
                return ExcCodes.ILLEGAL_ADDRESS
            with self._lock:
                self._image[address:address + count] = [int(v) for v in set_values]
            for f in touched:
                if self._on_write is not None:
                    self._on_write(f.name, self.get_field(f.name))
            return None
        with self._lock:
            image = list(self._image)
        if self._take_fault(('nan',)):
            for f in self.rmap.fields:
                if f.kind == 'float32':
                    image[f.address:f.address + 2] = f.encode_raw(math.nan)
        current_registers[off:off + count] = image[address:address + count]
        return None

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            return data
        mode = self._take_fault(('crc', 'no_response'))
        if mode == 'no_response':
            return b''
        if mode == 'crc' and len(data) >= 4:
            return data[:-1] + bytes([data[-1] ^ 0xA5])
        return data

    # -- life cycle ------------------------------------------------------------------------------
    async def start(self) -> None:
        """Listen (TCP) or open the serial port (RTU) and serve in the background."""
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer, ModbusTcpServer
        from pymodbus.simulator import DataType, SimData, SimDevice

        logging.getLogger('pymodbus').setLevel(logging.CRITICAL)
        device = SimDevice(
            id=self.rmap.device_id,
            simdata=[SimData(0, count=len(self._image), values=0, datatype=DataType.REGISTERS)],
            action=self._action)
        s = self.settings
        if s.transport == 'tcp':
            self._server = ModbusTcpServer(device, address=(s.host, s.port),
                                           trace_packet=self._trace_packet)
        else:
            self._server = ModbusSerialServer(
                device, framer=FramerType.RTU, port=s.serial_port, baudrate=s.baudrate,
                parity=s.parity, stopbits=s.stopbits, bytesize=8,
                trace_packet=self._trace_packet)
        await self._server.serve_forever(background=True)

    async def stop(self) -> None:
        """Stop serving."""
        if self._server is not None:
            server, self._server = self._server, None
            await server.shutdown()
