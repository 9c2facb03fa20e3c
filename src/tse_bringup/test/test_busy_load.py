"""The benches' busy-loop processes start, spin and stop."""
from __future__ import annotations

import os
import time

from tse_bringup.testing.busy_load import start_busy, stop_busy


def _cpu_s(pid: int) -> float:
    fields = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def test_busy_processes_spin_until_stopped() -> None:
    procs = start_busy(2)
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and min(_cpu_s(p.pid) for p in procs) < 0.05:
            time.sleep(0.02)
        assert all(p.poll() is None for p in procs)
        assert min(_cpu_s(p.pid) for p in procs) >= 0.05       # they do spin
    finally:
        stop_busy(procs)
    assert all(p.returncode is not None for p in procs)
