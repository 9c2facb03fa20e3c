"""Busy-loop processes that load the machine for benches and overload runs (no ROS)."""
from __future__ import annotations

import subprocess
import sys

__all__ = ['start_busy', 'stop_busy']


def start_busy(n: int) -> list[subprocess.Popen]:
    """``n`` busy-loop processes (pure CPU spin, ``while True: pass``) to load the machine."""
    return [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                             stdin=subprocess.DEVNULL) for _ in range(n)]


def stop_busy(procs: list[subprocess.Popen]) -> None:
    """Stop the processes of :func:`start_busy` (each by its own handle)."""
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
