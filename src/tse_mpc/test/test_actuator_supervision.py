"""Unit tests of :mod:`tse_mpc.actuator_supervision` (no ROS)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_mpc.actuator_supervision import ActuatorEnvelope, ActuatorMonitor, FollowSettings
from tse_mpc.limits import InputLimits
from tse_mpc.npi_control import SpeedLimits


def drive(tolerance=5.0, timeout_s=3.0, lag_s=0.5) -> ActuatorMonitor:
    return ActuatorMonitor('screw speed', 'rpm', FollowSettings(tolerance, timeout_s, lag_s))


def test_envelope_rejects_loosening_and_accepts_anything_inside():
    env = ActuatorEnvelope('screw_speed', 'rpm', 90.0, 200.0, 10.0)
    assert env.violation(110.0, 170.0, 5.0) is None
    assert env.violation(90.0, 200.0, 10.0) is None
    assert 'above the engineering envelope 200' in env.violation(110.0, 1200.0, 5.0)
    assert 'below the engineering envelope 90' in env.violation(50.0, 170.0, 5.0)
    assert 'exceeds the engineering envelope 10' in env.violation(110.0, 170.0, 100.0)
    with pytest.raises(ValueError, match='minimum < maximum'):
        ActuatorEnvelope('screw_speed', 'rpm', 200.0, 90.0, 10.0)
    with pytest.raises(ValueError, match='finite'):
        ActuatorEnvelope('screw_speed', 'rpm', 90.0, math.inf, 10.0)


def test_reference_prefers_the_fresh_readback_then_the_last_command_never_a_measurement():
    m = drive()
    assert m.reference(0.0, 2.0) is None
    m.observed(142.0, 1.0, auto=False)          # the operator's manual command
    ref = m.reference(30.0, 2.0)
    assert ref.value == 142.0 and ref.source == 'last command sent'
    m.readback(139.0, 29.5)                      # the drive holds 139 (e.g. clamped)
    ref = m.reference(30.0, 2.0)
    assert ref.value == 139.0 and ref.source == 'read-back set-point'
    ref = m.reference(40.0, 2.0)                 # read-back stale: the command again
    assert ref.value == 142.0
    m.readback(math.nan, 40.0)                   # a NaN read-back is ignored
    assert m.reference(40.0, 2.0).value == 142.0


def test_foreign_commands_are_told_from_own_ones_only_in_auto():
    m = drive()
    for v in (140.0, 140.5, 141.0):
        m.sent(v)
        assert not m.observed(v, 1.0, auto=True)
    assert m.observed(221.0, 2.0, auto=True)
    assert not m.observed(150.0, 3.0, auto=False)       # MANUAL: the operator's command
    assert m.foreign_count == 1 and m.last_foreign == (221.0, 2.0)
    assert m.foreign_since(5.0, 10.0) == (221.0, 2.0)
    assert m.foreign_since(13.0, 10.0) is None


def test_own_command_memory_forgets_the_oldest():
    m = ActuatorMonitor('screw speed', 'rpm', FollowSettings(5.0, 3.0), memory=3)
    for v in (1.0, 2.0, 3.0, 4.0):
        m.sent(v)
    assert m.observed(1.0, 0.0, auto=True)          # forgotten: counts as foreign
    assert not m.observed(4.0, 0.0, auto=True)


def test_a_following_drive_with_offset_and_lag_is_never_accused():
    """The ZSK-25 drive: +1 rpm offset, 0.5 s lag, command ramps at 5 rpm/s for a minute."""
    m = drive()
    n, t = 141.0, 0.0
    cmd = 140.0
    for k in range(600):
        t = 0.1 * k
        cmd = 140.0 + 20.0 * math.sin(2 * math.pi * t / 25.0)   # |dN/dt| <= 5 rpm/s
        n += (cmd + 1.0 - n) * (1 - math.exp(-0.1 / 0.5))
        assert m.check_following(t, cmd, n) is None
    assert 0.5 < m.offset < 1.5


def test_a_tripped_drive_is_detected_after_the_timeout_not_before():
    m = drive()
    for k in range(50):
        assert m.check_following(0.1 * k, 140.0, 141.0) is None
    n = 141.0
    detected = None
    for k in range(50, 150):
        t = 0.1 * k
        n = max(0.0, n - 1.0)                     # ramps to a stop at 10 rpm/s
        why = m.check_following(t, 140.0, n)
        if why and detected is None:
            detected = t
    assert detected is not None and 'does not follow' in m.check_following(15.0, 140.0, 0.0)
    # discrepancy above 5 rpm from about t = 5.5 s; reported once it lasted 3 s
    assert 8.4 <= detected <= 8.8


def test_stale_measurement_neither_accuses_nor_clears():
    m = drive(timeout_s=1.0)
    for k in range(30):
        m.check_following(0.1 * k, 140.0, 100.0)
    assert m.check_following(3.1, 140.0, None) is None
    assert m.check_following(3.2, 140.0, 100.0) is not None


def test_check_off_with_zero_timeout():
    m = drive(timeout_s=0.0)
    for k in range(100):
        assert m.check_following(0.1 * k, 140.0, 0.0) is None


def test_restart_clears_the_timer():
    m = drive(timeout_s=1.0)
    for k in range(15):
        m.check_following(0.1 * k, 140.0, 100.0)
    m.restart()
    assert m.check_following(1.6, 140.0, 100.0) is None


@pytest.mark.parametrize('prev', [333.8, 171.0, 172.5, 100.0, 60.0])
def test_input_limits_return_from_outside_at_the_rate_limit(prev):
    lim = InputLimits((110.0, 2.0), (170.0, 10.0), (5.0, 0.1))
    p = np.array([prev, 6.0])
    for _ in range(100):
        nxt = lim.clamp(p, np.array([prev, 6.0]), 1.0)    # target: stay outside
        assert abs(nxt[0] - p[0]) <= 5.0 + 1e-12
        if lim.contains(p)[0]:
            assert lim.contains(nxt)[0]
        p = nxt
    assert lim.contains(p)[0]


def test_input_limits_inside_is_unchanged():
    lim = InputLimits((110.0, 2.0), (170.0, 10.0), (5.0, 0.1))
    lo, hi = lim.first_move_interval(np.array([140.0, 6.0]), 1.0)
    np.testing.assert_allclose(lo, [135.0, 5.9])
    np.testing.assert_allclose(hi, [145.0, 6.1])
    lo, hi = lim.first_move_interval(np.array([168.0, 9.95]), 1.0)
    np.testing.assert_allclose(hi, [170.0, 10.0])


def test_speed_limits_contains():
    lim = SpeedLimits(95.0, 165.0, 5.0)
    assert lim.contains(95.0) and lim.contains(165.0)
    assert not lim.contains(165.1) and not lim.contains(math.nan)
