"""Closed-loop metrics against hand-computed values."""
from __future__ import annotations

import numpy as np
import pytest

from tse_mpc.loop_metrics import (
    CommandLimits, command_checks, integral_errors, moving_average, overshoot_percent,
    percentiles_ms, piecewise_reference, settling_time, steady_state_error)


def test_first_order_step_metrics_match_analytic_values():
    t = np.arange(0.0, 600.0, 1.0)
    tau = 50.0
    y = 211.0 + np.where(t >= 100, 1.0 - np.exp(-(t - 100) / tau), 0.0)
    r = piecewise_reference(t, 211.0, [(100.0, 212.0)])
    iae, ise = integral_errors(t, r, y)
    # ∫ e^{-s/τ} ds = τ (1 - e^{-499/τ}), plus the trapezoid over the set-point jump between
    # the samples at 99 s and 100 s (0.5 °C·s); the rule's own error is O(dt²/τ)
    assert iae == pytest.approx(tau * (1 - np.exp(-499 / tau)) + 0.5, rel=2e-3)
    assert ise == pytest.approx(tau / 2 * (1 - np.exp(-2 * 499 / tau)) + 0.5, rel=5e-3)
    # enters the ±0.2 band when 1 - e^{-s/τ} >= 0.8: s = τ ln 5
    assert settling_time(t, y, 212.0, 0.2, 100.0) == pytest.approx(tau * np.log(5), abs=1.0)
    assert overshoot_percent(t, y, 211.0, 212.0, 100.0) == 0.0
    assert steady_state_error(t, r, y, 60.0) == pytest.approx(0.0, abs=1e-4)


def test_overshoot_and_never_settling():
    t = np.arange(0.0, 100.0, 1.0)
    y = np.where(t >= 10, 1.3, 0.0)
    assert overshoot_percent(t, y, 0.0, 1.0, 10.0) == pytest.approx(30.0)
    assert settling_time(t, y, 1.0, 0.1, 10.0) == float('inf')
    down = np.where(t >= 10, -1.2, 0.0)
    assert overshoot_percent(t, down, 0.0, -1.0, 10.0) == pytest.approx(20.0)


def test_command_checks_count_bound_and_rate_violations():
    t = np.arange(6.0)
    u = np.array([140.0, 145.0, 150.0, 156.0, 171.0, 170.0])
    c = command_checks(t, u, CommandLimits(110.0, 170.0, 5.0, 1.0))
    assert c['bound_violations'] == 1
    assert c['rate_violations'] == 2  # +6 and +15
    assert c['max_move_per_period'] == pytest.approx(15.0)
    # a 2 s gap allows twice the move
    c2 = command_checks(np.array([0.0, 2.0]), np.array([140.0, 150.0]),
                        CommandLimits(110.0, 170.0, 5.0, 1.0))
    assert c2['rate_violations'] == 0


def test_moving_average_ignores_nan_and_percentiles():
    y = np.array([1.0, np.nan, 3.0, 3.0, 3.0])
    m = moving_average(y, 3)
    assert m[0] == pytest.approx(1.0) and m[2] == pytest.approx(3.0)
    p = percentiles_ms(np.array([1.0, 2.0, 3.0, 2000.0]), deadline_ms=1000.0)
    assert p['missed_deadlines'] == 1 and p['max_ms'] == 2000.0
