"""Bounds, rate limit and watchdog of the command guard (pure state machine, simulated time)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tse_drivers.command_guard import CommandGuard, GuardSettings, GuardState
from tse_drivers.interface import DriverConfigError

SPEED = GuardSettings(low=100.0, high=200.0, rate_limit_per_s=10.0, watchdog_timeout_s=3.0,
                      on_timeout='hold', safe_value=140.0, max_step_dt_s=0.2)


def run(guard: CommandGuard, t0: float, t1: float, dt: float = 0.1) -> list[float]:
    out = []
    n = int(round((t1 - t0) / dt))
    for k in range(1, n + 1):
        y = guard.step(t0 + k * dt)
        out.append(y)
    return out


def test_unsynced_guard_writes_nothing():
    g = CommandGuard(SPEED)
    assert g.state is GuardState.UNSYNCED
    g.command(150.0, 0.0)
    assert g.step(0.1) is None


def test_ramps_to_a_step_command_at_the_rate_limit():
    g = CommandGuard(SPEED)
    g.sync(140.0, 0.0)
    assert g.state is GuardState.REMOTE_WAITING
    v = g.command(150.0, 0.0)
    assert v.accepted and v.target == 150.0 and v.reason is None
    ys = run(g, 0.0, 1.5)
    # 10 rpm/s x 0.1 s = 1 rpm per step: 141, 142, ... 150, then held.
    np.testing.assert_allclose(ys[:10], 140.0 + np.arange(1, 11), atol=1e-9)
    np.testing.assert_allclose(ys[10:], 150.0, atol=1e-12)
    assert g.state is GuardState.REMOTE_ACTIVE
    # Nine steps are cut to 1 rpm; the tenth lands on 150 up to rounding.
    assert g.counters['rate_limited_steps'] in (9, 10)


def test_out_of_range_command_is_clamped_and_counted():
    g = CommandGuard(SPEED)
    g.sync(195.0, 0.0)
    v = g.command(500.0, 0.0)
    assert v.accepted and v.target == 200.0
    assert 'clamped to 200' in v.reason
    assert max(run(g, 0.0, 2.0)) == pytest.approx(200.0)
    assert g.counters['clamped'] == 1


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_rejected_and_does_not_feed_the_watchdog(bad):
    g = CommandGuard(SPEED)
    g.sync(140.0, 0.0)
    g.command(150.0, 0.0)
    for k in range(1, 40):
        v = g.command(bad, 0.1 * k)
        assert not v.accepted and 'non-finite' in v.reason
        g.step(0.1 * k)
    assert g.counters['rejected'] == 39
    assert g.watchdog_tripped, 'NaN commands must not keep the watchdog alive'


def test_watchdog_hold_keeps_the_last_output():
    g = CommandGuard(SPEED)
    g.sync(140.0, 0.0)
    g.command(160.0, 0.0)
    ys = run(g, 0.0, 1.0)          # ramping: 150 after 1 s
    assert ys[-1] == pytest.approx(150.0)
    ys = run(g, 1.0, 8.0)          # no command since t = 0: trips at t > 3 s
    assert g.state is GuardState.WATCHDOG_HOLD
    assert g.counters['watchdog_trips'] == 1
    trip = next(i for i, y in enumerate(ys) if y == ys[-1])
    held = ys[trip]
    assert ys[-1] == held
    # The output rose until the trip (t = 3.0 s -> 3.1 s), then froze: 160 reached at 2 s.
    assert held == pytest.approx(160.0)


def test_watchdog_hold_freezes_a_ramp_in_progress():
    g = CommandGuard(GuardSettings(low=100.0, high=200.0, rate_limit_per_s=1.0,
                                   watchdog_timeout_s=2.0))
    g.sync(140.0, 0.0)
    g.command(160.0, 0.0)
    ys = run(g, 0.0, 6.0)
    # Rises 0.1 per step until the trip after 2 s (2.1 s is the first step past it).
    assert max(ys) == pytest.approx(142.0)
    assert ys[-1] == pytest.approx(142.0)


def test_watchdog_ramp_goes_to_the_safe_value_within_the_rate_limit():
    s = GuardSettings(low=100.0, high=200.0, rate_limit_per_s=5.0, watchdog_timeout_s=1.0,
                      on_timeout='ramp', safe_value=140.0)
    g = CommandGuard(s)
    g.sync(170.0, 0.0)
    g.command(170.0, 0.0)
    ys = np.array(run(g, 0.0, 10.0))
    assert g.state is GuardState.WATCHDOG_RAMP
    steps = np.abs(np.diff(np.concatenate([[170.0], ys])))
    assert steps.max() <= 5.0 * 0.1 + 1e-9
    assert ys[-1] == pytest.approx(140.0)
    # 30 rpm at 5 rpm/s = 6 s of ramp after the trip at ~1.1 s.
    first = int(np.argmax(ys <= 140.0 + 1e-9))
    assert (first + 1) * 0.1 == pytest.approx(1.0 + 0.1 + 6.0, abs=0.15)


def test_a_fresh_command_recovers_from_the_watchdog_without_a_step():
    g = CommandGuard(SPEED)
    g.sync(140.0, 0.0)
    run(g, 0.0, 5.0)
    assert g.watchdog_tripped
    v = g.command(120.0, 5.0)
    assert v.accepted
    assert g.state is GuardState.REMOTE_ACTIVE
    assert g.counters['watchdog_recoveries'] == 1
    ys = run(g, 5.0, 8.0)
    assert np.abs(np.diff([140.0, *ys])).max() <= 1.0 + 1e-9
    assert ys[-1] == pytest.approx(120.0)


def test_local_mode_tracks_and_ignores_commands_then_transfers_bumplessly():
    g = CommandGuard(SPEED, remote=False)
    g.sync(150.0, 0.0)
    assert g.state is GuardState.LOCAL
    v = g.command(180.0, 0.1)
    assert not v.accepted and 'local' in v.reason
    assert g.step(0.2) is None
    g.sync(152.0, 0.3)              # the operator moved the set-point
    g.set_remote(True, 0.4)
    assert g.state is GuardState.REMOTE_WAITING
    assert g.step(0.5) == pytest.approx(152.0), 'first remote output = device value'
    g.command(160.0, 0.5)
    assert g.step(0.6) == pytest.approx(153.0)


def test_a_long_pause_between_steps_cannot_make_a_jump():
    g = CommandGuard(SPEED)
    g.sync(140.0, 0.0)
    g.command(190.0, 0.0)
    y = g.step(2.5)                 # 2.5 s late: only max_step_dt_s = 0.2 s is integrated
    assert y == pytest.approx(142.0)


def test_a_device_outside_the_bounds_is_not_taken_over_until_it_is_back():
    g = CommandGuard(SPEED)
    g.sync(60.0, 0.0)               # device below the guard's low bound (machine slow)
    assert g.state is GuardState.OUT_OF_BOUNDS
    for k in range(1, 11):
        g.command(140.0, 0.1 * k)
        assert g.step(0.1 * k) is None, 'neither 60 rpm nor a jump to 100 rpm is written'
    assert g.counters['out_of_bounds_steps'] == 10
    g.sync(104.0, 1.1)              # the operator brought it into the envelope
    ys = []
    for k in range(1, 50):
        g.command(140.0, 1.1 + 0.1 * (k - 1))
        ys.append(g.step(1.1 + 0.1 * k))
    assert ys[0] == pytest.approx(105.0)
    assert np.abs(np.diff([104.0, *ys])).max() <= 1.0 + 1e-9
    assert ys[-1] == pytest.approx(140.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.01, 0.5), st.one_of(
    st.floats(-1e4, 1e4), st.just(math.nan), st.just(math.inf), st.none())),
    min_size=1, max_size=80))
def test_property_output_never_moves_faster_than_the_rate_limit(events):
    g = CommandGuard(SPEED)
    g.sync(140.0, 0.0)
    t, y_prev = 0.0, 140.0
    for dt, cmd in events:
        t += dt
        if cmd is not None:
            g.command(cmd, t)
        y = g.step(t)
        assert y is not None and math.isfinite(y)
        assert abs(y - y_prev) <= SPEED.rate_limit_per_s * min(dt, SPEED.max_step_dt_s) + 1e-9
        assert SPEED.low - 1e-9 <= y <= SPEED.high + 1e-9
        y_prev = y


@pytest.mark.parametrize('kwargs, match', [
    (dict(low=10.0, high=5.0, rate_limit_per_s=1.0), 'guard.low'),
    (dict(low=0.0, high=5.0, rate_limit_per_s=0.0), 'rate_limit_per_s must be > 0'),
    (dict(low=0.0, high=5.0, rate_limit_per_s=1.0, on_timeout='stop'), 'on_timeout'),
    (dict(low=0.0, high=5.0, rate_limit_per_s=1.0, on_timeout='ramp'), 'safe_value is required'),
    (dict(low=0.0, high=5.0, rate_limit_per_s=1.0, safe_value=9.0), 'safe_value 9.0'),
    (dict(low=0.0, high=math.nan, rate_limit_per_s=1.0), 'guard.high must be finite'),
])
def test_bad_settings_are_refused_naming_the_field(kwargs, match):
    with pytest.raises(DriverConfigError, match=match):
        GuardSettings(**kwargs)


def test_a_device_above_the_bounds_at_a_take_over_is_clamped_and_written_at_once():
    g = CommandGuard(SPEED)
    g.sync(250.0, 0.0)              # e.g. written at the HMI while the bridge was away
    assert g.state is GuardState.REMOTE_WAITING and g.output == 200.0
    assert g.counters['clamped_syncs'] == 1
    assert g.step(0.1) == pytest.approx(200.0), 'the high bound, at once'
    g.command(180.0, 0.1)
    ys = run(g, 0.1, 3.0)
    assert np.abs(np.diff([200.0, *ys])).max() <= 1.0 + 1e-9
    assert ys[-1] == pytest.approx(180.0)


def test_local_mode_tracks_a_device_above_the_bounds_without_clamping():
    g = CommandGuard(SPEED, remote=False)
    g.sync(250.0, 0.0)
    assert g.output == 250.0 and g.step(0.1) is None and g.counters['clamped_syncs'] == 0


@pytest.mark.parametrize('foreign, first', [(250.0, 200.0), (20.0, 100.0), (170.0, 170.0)])
def test_restore_clamps_a_foreign_value_and_returns_to_the_command_at_the_rate_limit(
        foreign, first):
    g = CommandGuard(SPEED)
    g.sync(150.0, 0.0)
    g.command(150.0, 0.0)
    run(g, 0.0, 0.5)
    assert g.restore(foreign, 0.5) and g.restoring
    assert g.step(0.5) == pytest.approx(first), 'clamped into the bounds, no ramp yet'
    ys = []
    for k in range(1, 80):
        g.command(150.0, 0.5 + 0.1 * k)
        ys.append(g.step(0.5 + 0.1 * k))
    assert np.abs(np.diff([first, *ys])).max() <= 1.0 + 1e-9
    assert ys[-1] == pytest.approx(150.0) and not g.restoring
    assert g.counters['restores'] == 1 and g.state is GuardState.REMOTE_ACTIVE


def test_restore_without_commands_returns_to_the_held_value_even_across_a_watchdog_trip():
    g = CommandGuard(SPEED)
    g.sync(150.0, 0.0)
    run(g, 0.0, 1.0)                # REMOTE_WAITING: holds the device's 150
    g.restore(190.0, 1.0)
    assert g.goal == 150.0
    ys = run(g, 1.0, 8.0)           # the watchdog trips at 3 s, during the way back
    assert g.state is GuardState.WATCHDOG_HOLD
    assert np.abs(np.diff([190.0, *ys])).max() <= 1.0 + 1e-9
    assert ys[-1] == pytest.approx(150.0), 'the held value, not the foreign 190'


def test_restore_of_an_unsynced_guard_is_a_sync():
    g = CommandGuard(SPEED)
    assert g.restore(160.0, 0.0) and g.output == 160.0 and g.counters['restores'] == 0
    assert not g.restore(math.nan, 0.1) and g.output == 160.0
