"""The simulator's stall watch (plain Python): a gap of the pacing timer worth 0.5 s of sim
time is a stall, with the steal time read around it; a shorter one or a paused timer is not."""
from __future__ import annotations

from pathlib import Path

import pytest

from tse_sim.pacing_stalls import STALL_SIM_S, StallWatch, read_steal_s


class FakeSteal:
    def __init__(self) -> None:
        self.s = 100.0

    def __call__(self) -> float:
        return self.s


def test_a_gap_worth_half_a_second_of_sim_time_is_a_stall_with_its_steal() -> None:
    steal = FakeSteal()
    w = StallWatch(steal)
    rtf, period = 50.0, 0.002
    t = 0.0
    for _ in range(100):                          # regular ticks: nothing
        assert w.tick(t, rtf, period) is None
        t += period
    # a gap just short of the threshold: (gap - period) x 50 < 0.5 s
    t += STALL_SIM_S / rtf - 0.001
    assert w.tick(t, rtf, period) is None
    steal.s += 0.020                              # the host took 20 ms of this vCPU
    t += 0.030
    stall = w.tick(t, rtf, period)
    assert stall is not None and w.stalls == 1
    assert stall.wall_gap_ms == pytest.approx(30.0)
    assert stall.sim_behind_s == pytest.approx((0.030 - period) * rtf)
    assert stall.steal_ms == pytest.approx(20.0)
    assert w.largest_gap_ms == pytest.approx(30.0)
    assert w.steal_since_start_s() == pytest.approx(0.020)
    assert stall.to_dict() == {'wall_gap_ms': 30.0, 'sim_behind_s': 1.4, 'steal_ms': 20.0}


def test_a_reset_forgets_the_last_tick_and_no_steal_counter_is_none() -> None:
    w = StallWatch(lambda: None)
    w.tick(0.0, 1.0, 0.1)
    w.reset()                                     # paused for 10 s: not a stall
    assert w.tick(10.0, 1.0, 0.1) is None
    stall = w.tick(11.0, 1.0, 0.1)                # 0.9 s of sim time late at 1x
    assert stall is not None and stall.steal_ms is None
    assert w.steal_since_start_s() is None


@pytest.mark.skipif(not Path('/proc/stat').exists(), reason='no /proc/stat here')
def test_steal_is_read_from_proc_stat() -> None:
    s = read_steal_s()
    assert isinstance(s, float) and s >= 0.0
