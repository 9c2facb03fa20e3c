"""The simulator's stall watch (plain Python): between two plant steps, a gap worth 0.5 s of
sim time is a stall, with the steal time read around it; a long tick (a catch-up burst,
commands taken before every step) is not; nor is a paused timer."""
from __future__ import annotations

from pathlib import Path

import pytest

from tse_sim.pacing_stalls import STALL_SIM_S, StallWatch, read_steal_s


class FakeSteal:
    def __init__(self) -> None:
        self.s = 100.0

    def __call__(self) -> float:
        return self.s


def _ticks(w: StallWatch, t: float, n: int, rtf: float, period: float, busy: float = 0.0005):
    """``n`` regular ticks of one step each, busy for ``busy`` s; the time after the last."""
    for _ in range(n):
        w.tick_started(t)
        assert w.step(t, rtf, period) is None
        w.tick_done(t + busy)
        t += period
    return t


def test_a_gap_worth_half_a_second_of_sim_time_is_a_stall_with_its_steal() -> None:
    steal = FakeSteal()
    w = StallWatch(steal)
    rtf, period = 50.0, 0.002
    t = _ticks(w, 0.0, 100, rtf, period)
    last = t - period                             # the last step started here
    # a gap just short of the threshold: (gap - period) x 50 < 0.5 s
    t = last + STALL_SIM_S / rtf + period - 0.001
    assert w.step(t, rtf, period) is None
    steal.s += 0.020                              # the host took 20 ms of this vCPU
    stall = w.step(t + 0.030, rtf, period)
    assert stall is not None and w.stalls == 1
    assert stall.wall_gap_ms == pytest.approx(30.0)
    assert stall.sim_behind_s == pytest.approx((0.030 - period) * rtf)
    assert stall.steal_ms == pytest.approx(20.0)
    assert w.largest_gap_ms == pytest.approx(30.0)
    assert w.steal_since_start_s() == pytest.approx(0.020)
    assert stall.to_dict() == {'wall_gap_ms': 30.0, 'sim_behind_s': 1.4, 'steal_ms': 20.0}


def test_a_long_tick_is_busy_not_stalled() -> None:
    w = StallWatch(FakeSteal())
    rtf, period = 50.0, 0.002
    t = _ticks(w, 0.0, 10, rtf, period)
    w.tick_started(t)
    for k in range(20):                           # a 20-step burst that took 40 ms
        assert w.step(t + 0.002 * k, rtf, period) is None
    w.tick_done(t + 0.040)
    assert w.step(t + 0.0401, rtf, period) is None and w.stalls == 0
    assert w.longest_tick_ms == pytest.approx(40.0)


def test_a_reset_forgets_the_last_tick_and_no_steal_counter_is_none() -> None:
    w = StallWatch(lambda: None)
    w.step(0.0, 1.0, 0.1)
    w.reset()                                     # paused for 10 s: not a stall
    assert w.step(10.0, 1.0, 0.1) is None
    stall = w.step(11.0, 1.0, 0.1)                # 0.9 s of sim time late at 1x
    assert stall is not None and stall.steal_ms is None
    assert w.steal_since_start_s() is None


@pytest.mark.skipif(not Path('/proc/stat').exists(), reason='no /proc/stat here')
def test_steal_is_read_from_proc_stat() -> None:
    s = read_steal_s()
    assert isinstance(s, float) and s >= 0.0
