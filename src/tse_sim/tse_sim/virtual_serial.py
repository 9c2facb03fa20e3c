"""A pair of connected pseudo-terminals made by socat: the virtual RS-232 cable.

``socat pty,raw,echo=0,link=A pty,raw,echo=0,link=B`` creates two ptys whose bytes cross
over; the virtual feeder opens ``A`` and the feeder bridge ``B``, and Modbus RTU frames travel
between them like over the thesis's RS-232 line.  Linux ptys accept neither parity nor a real
baud rate: use 8N2 (11 bits per character, as Modbus asks for when there is no parity); the
bridge's frame timing is computed from the configured baud rate all the same.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

__all__ = ['PtyPair', 'SocatMissing']


class SocatMissing(RuntimeError):
    """socat is not installed."""


class PtyPair:
    """Two linked ptys; a context manager that kills socat's process group on exit.

    Parameters
    ----------
    directory : path, optional
        Where the two symlinks go (default: a new temporary directory).
    timeout_s : float
        How long to wait for socat to create the links, s.
    """

    def __init__(self, directory: str | Path | None = None, timeout_s: float = 5.0) -> None:
        exe = shutil.which('socat')
        if exe is None:
            raise SocatMissing('socat not found: apt-get install socat')
        self._tmp = None if directory is not None else tempfile.mkdtemp(prefix='tse_pty_')
        d = Path(directory if directory is not None else self._tmp)
        d.mkdir(parents=True, exist_ok=True)
        self.device_end = str(d / 'feeder')
        self.bridge_end = str(d / 'bridge')
        for p in (self.device_end, self.bridge_end):
            if os.path.lexists(p):
                os.unlink(p)
        self._proc = subprocess.Popen(
            [exe, f'pty,raw,echo=0,link={self.device_end}',
             f'pty,raw,echo=0,link={self.bridge_end}'],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            start_new_session=True)
        t0 = time.monotonic()
        while not (os.path.exists(self.device_end) and os.path.exists(self.bridge_end)):
            if self._proc.poll() is not None:
                err = self._proc.stderr.read().decode() if self._proc.stderr else ''
                raise RuntimeError(f'socat exited with {self._proc.returncode}: {err}')
            if time.monotonic() - t0 > timeout_s:
                self.close()
                raise TimeoutError(f'socat did not create the ptys within {timeout_s} s')
            time.sleep(0.01)

    @property
    def pid(self) -> int:
        return self._proc.pid

    def alive(self) -> bool:
        return self._proc.poll() is None

    def close(self) -> None:
        """Kill socat (its whole process group) and remove the links."""
        if self._proc.poll() is None:
            try:
                os.killpg(self._proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self._proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                os.killpg(self._proc.pid, signal.SIGKILL)
                self._proc.wait(timeout=2.0)
        if self._proc.stderr:
            self._proc.stderr.close()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> PtyPair:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
