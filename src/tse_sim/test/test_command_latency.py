"""Where a late command's time went (plain Python): transport (write -> stored here) against
queue (stored -> taken before a plant step), in sim time at the run's real-time factor."""
from __future__ import annotations

import pytest

from tse_sim.command_latency import LATE_SIM_S, CommandLatency

MS = 1_000_000
T = '/tse/drive/screw_speed/command'


def test_a_prompt_command_is_not_late_and_a_slow_one_says_where_its_time_went() -> None:
    c = CommandLatency()
    # 1 ms transport, 2 ms queue at 50x: 0.15 s of sim time
    assert c.take(T, 1000 * MS, 1001 * MS, 1003 * MS, 50.0) is None
    # 30 ms in transport, 1 ms in the queue: 1.55 s of sim time at 50x
    late = c.take(T, 2000 * MS, 2030 * MS, 2031 * MS, 50.0)
    assert late is not None and late.sim_late_s == pytest.approx(1.55) and 1.55 >= LATE_SIM_S
    assert late.transport_ms == pytest.approx(30.0) and late.queue_ms == pytest.approx(1.0)
    assert late.to_dict() == {'topic': T, 'transport_ms': 30.0, 'queue_ms': 1.0,
                              'sim_late_s': 1.55}
    # the simulator's own queue: stored at once, taken 12 ms later
    q = c.take(T, 3000 * MS, 3000 * MS, 3012 * MS, 50.0)
    assert q is not None and q.queue_ms > q.transport_ms
    assert (c.taken, c.late) == (3, 2)
    assert c.max_transport_ms == pytest.approx(30.0) and c.max_queue_ms == pytest.approx(12.0)


def test_the_same_delay_is_late_only_at_a_high_real_time_factor() -> None:
    c = CommandLatency()
    assert c.take(T, 0 + MS, 20 * MS, 21 * MS, 1.0) is None        # 20 ms at 1x: nothing
    assert c.take(T, 0 + MS, 20 * MS, 21 * MS, 50.0) is not None   # 1 s of sim time at 50x


def test_a_command_without_middleware_stamps_is_left_out() -> None:
    c = CommandLatency()
    assert c.take(T, None, 5 * MS, 900 * MS, 50.0) is None
    assert c.take(T, 5 * MS, 0, 900 * MS, 50.0) is None
    assert (c.taken, c.late, c.max_queue_ms) == (2, 0, 0.0)
