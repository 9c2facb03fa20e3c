"""Modbus RTU frame timing and frame checks for a serial line.

Modbus over serial line (V1.02, section 2.5.1.1): a character is 1 start bit, the data bits,
an optional parity bit and the stop bits; frames are separated by a silent interval of at least
3.5 character times (t3.5) and a frame must not hold a gap above 1.5 characters (t1.5).  Above
19200 baud the specification fixes t1.5 = 750 us and t3.5 = 1.75 ms.

.. math::

    t_{char} = \\frac{1 + n_{data} + n_{parity} + n_{stop}}{baud}, \\quad
    t_{3.5} = 3.5\\,t_{char}, \\quad t_{frame}(n) = n\\,t_{char}

The bridge spaces its requests by at least t3.5 after the end of the previous response and
requires a response timeout that covers the request and the longest response on the wire plus
the device's turnaround time.
"""
from __future__ import annotations

from dataclasses import dataclass

from pymodbus.framer.rtu import FramerRTU

from tse_drivers.interface import DriverConfigError

__all__ = ['SerialLine', 'read_response_bytes', 'write_response_bytes', 'read_request_bytes',
           'write_request_bytes', 'rtu_frame_status', 'EXCEPTION_RESPONSE_BYTES']

EXCEPTION_RESPONSE_BYTES = 5  # address, function | 0x80, exception code, CRC (2)


@dataclass(frozen=True)
class SerialLine:
    """Character format of a serial line.

    Parameters
    ----------
    baudrate : int
        Bits per second (> 0).
    bytesize : int
        Data bits, 7 or 8 (RTU needs 8).
    parity : {'N', 'E', 'O'}
        Parity.
    stopbits : int
        1 or 2.
    """

    baudrate: int = 19200
    bytesize: int = 8
    parity: str = 'E'
    stopbits: int = 1

    def __post_init__(self) -> None:
        if self.baudrate <= 0:
            raise DriverConfigError(f'baudrate must be > 0, got {self.baudrate}')
        if self.bytesize != 8:
            raise DriverConfigError(f'Modbus RTU needs 8 data bits, got {self.bytesize}')
        if self.parity not in ('N', 'E', 'O'):
            raise DriverConfigError(f"parity must be 'N', 'E' or 'O', got {self.parity!r}")
        if self.stopbits not in (1, 2):
            raise DriverConfigError(f'stopbits must be 1 or 2, got {self.stopbits}')

    @property
    def bits_per_char(self) -> int:
        """Start + data + parity + stop bits of one character."""
        return 1 + self.bytesize + (0 if self.parity == 'N' else 1) + self.stopbits

    @property
    def char_time_s(self) -> float:
        """Duration of one character on the wire, s."""
        return self.bits_per_char / self.baudrate

    @property
    def t1_5_s(self) -> float:
        """Longest allowed gap inside a frame, s (750 us above 19200 baud)."""
        return 750e-6 if self.baudrate > 19200 else 1.5 * self.char_time_s

    @property
    def t3_5_s(self) -> float:
        """Shortest silent interval between frames, s (1.75 ms above 19200 baud)."""
        return 1.75e-3 if self.baudrate > 19200 else 3.5 * self.char_time_s

    def frame_time_s(self, n_bytes: int) -> float:
        """Time to send a frame of ``n_bytes`` bytes, s."""
        return n_bytes * self.char_time_s

    def min_timeout_s(self, request_bytes: int, response_bytes: int,
                      turnaround_s: float) -> float:
        """Shortest sensible response timeout of one transaction, s.

        Request on the wire, the device's turnaround, the response on the wire and one
        t3.5 for the receiver to see the end of the frame.
        """
        return (self.frame_time_s(request_bytes) + turnaround_s
                + self.frame_time_s(response_bytes) + self.t3_5_s)


def read_request_bytes() -> int:
    """RTU bytes of a read holding/input registers request (fc 3/4)."""
    return 8  # address, function, start (2), count (2), CRC (2)


def read_response_bytes(count: int) -> int:
    """RTU bytes of the response to a read of ``count`` registers."""
    return 5 + 2 * count  # address, function, byte count, data, CRC (2)


def write_request_bytes(count: int) -> int:
    """RTU bytes of a write multiple registers request (fc 16) of ``count`` registers."""
    return 9 + 2 * count  # address, function, start (2), count (2), byte count, data, CRC


def write_response_bytes() -> int:
    """RTU bytes of the response to a write multiple registers request."""
    return 8


def rtu_frame_status(data: bytes, expected_len: int) -> str:
    """Classify a received RTU buffer against the response that is expected.

    Parameters
    ----------
    data : bytes
        Bytes received so far for the pending transaction.
    expected_len : int
        Length of the normal response (an exception response is 5 bytes).

    Returns
    -------
    str
        ``'incomplete'``, ``'ok'`` or ``'crc_error'``.
    """
    if len(data) < 2:
        return 'incomplete'
    n = EXCEPTION_RESPONSE_BYTES if data[1] & 0x80 else expected_len
    if len(data) < n:
        return 'incomplete'
    frame = data[:n]
    crc = (frame[-2] << 8) | frame[-1]
    return 'ok' if FramerRTU.check_CRC(frame[:-2], crc) else 'crc_error'
