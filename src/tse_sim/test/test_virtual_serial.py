"""The socat pty pair: bytes cross over both ways, and closing kills socat and removes links."""
from __future__ import annotations

import os
import time

import serial

from tse_sim.virtual_serial import PtyPair


def _read(port: serial.Serial, n: int, timeout_s: float = 2.0) -> bytes:
    data = b''
    t0 = time.monotonic()
    while len(data) < n and time.monotonic() - t0 < timeout_s:
        data += port.read(n - len(data))
    return data


def test_pty_pair_crosses_bytes_and_cleans_up(tmp_path):
    pty = PtyPair(directory=tmp_path / 'line')
    try:
        a = serial.Serial(pty.device_end, baudrate=19200, parity='N', stopbits=2, timeout=0.1)
        b = serial.Serial(pty.bridge_end, baudrate=19200, parity='N', stopbits=2, timeout=0.1)
        frame = bytes(range(256))
        a.write(frame)
        assert _read(b, len(frame)) == frame
        b.write(b'\x01\x03\x00\x00\x00\x0a\xc5\xcd')
        assert _read(a, 8) == b'\x01\x03\x00\x00\x00\x0a\xc5\xcd'
        a.close()
        b.close()
        assert pty.alive()
    finally:
        pty.close()
    assert not pty.alive()
    assert not os.path.lexists(pty.device_end) and not os.path.lexists(pty.bridge_end)
    try:
        os.kill(pty.pid, 0)
        alive = True
    except ProcessLookupError:
        alive = False
    assert not alive, 'socat is gone'
