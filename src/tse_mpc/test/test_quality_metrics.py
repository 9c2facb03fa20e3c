"""Quality-run figures: they must see a bad estimate, off-spec product and a jumping actuator."""
import math

import numpy as np
import pytest

from tse_mpc.quality_metrics import estimate_rmse, measured_off_spec, wire_checks


def test_rmse_counts_every_sample_and_a_missing_estimate_spoils_it():
    t = np.arange(10.0)
    truth = np.full(10, 2.0)
    est = truth + np.r_[np.zeros(5), np.full(5, 0.1)]
    rmse, n = estimate_rmse(t, truth, est)
    assert n == 10 and rmse == pytest.approx(math.sqrt(0.5 * 0.01))
    assert estimate_rmse(t, truth, est, t_from_s=5.0)[0] == pytest.approx(0.1)
    est[7] = math.nan
    assert math.isnan(estimate_rmse(t, truth, est)[0])


def test_off_spec_of_a_linear_transition_in_log_space():
    # ln MI moves linearly from ln 1.83 to ln 3.21 in 100 s, starting 20 s after the change
    t = np.arange(0.0, 400.0, 1.0)
    a, b = math.log(1.83), math.log(3.21)
    frac = np.clip((t - 20.0) / 100.0, 0.0, 1.0)
    mi = np.exp(a + (b - a) * frac)
    f = np.full(t.size, 6.0)
    r = measured_off_spec(t, mi, f, 0.0, 400.0, 1.83, 3.21, 0.05, hold_s=100.0)
    band = (math.log1p(0.05) - math.log1p(-0.05)) / (b - a)        # band width, fraction
    # leaves the old band after log1p(0.05)/(b-a) of the way, enters the new at 1 - ...
    leave = 20.0 + 100.0 * math.log1p(0.05) / (b - a)
    enter = 20.0 + 100.0 * (1.0 + math.log1p(-0.05) / (b - a))
    assert r.settled and band > 0
    assert r.off_spec_s == pytest.approx(enter - leave, abs=1.01)
    assert r.off_spec_kg == pytest.approx(r.off_spec_s * 6.0 / 3600.0)
    assert r.transition_s == pytest.approx(enter, abs=1.01)
    assert r.transition_kg == pytest.approx(math.ceil(enter) * 6.0 / 3600.0)
    assert r.excursions == 0
    # a run that ends before the MI arrives never settles
    r2 = measured_off_spec(t, mi, f, 0.0, 90.0, 1.83, 3.21, 0.05)
    assert not r2.settled and math.isinf(r2.transition_s)
    assert (r.after_s, r.after_kg) == (0.0, 0.0)
    # a later excursion out of the new band is counted after the transition, not in it; the
    # transition is the first entry that held for hold_s
    mi2 = mi.copy()
    mi2[300:320] = 3.21 * 1.08
    r3 = measured_off_spec(t, mi2, f, 0.0, 400.0, 1.83, 3.21, 0.05, hold_s=100.0)
    assert r3.excursions == 1
    assert r3.off_spec_s == pytest.approx(r.off_spec_s)
    assert r3.after_s == pytest.approx(20.0) and r3.after_kg == pytest.approx(20 * 6 / 3600)
    assert r3.transition_s == pytest.approx(r.transition_s)
    # 185 s in the band before the excursion, 80 s after it: never 200 s in a row
    r4 = measured_off_spec(t, mi2, f, 0.0, 400.0, 1.83, 3.21, 0.05, hold_s=200.0)
    assert not r4.settled and math.isinf(r4.transition_s)
    assert r4.off_spec_s == pytest.approx(r.off_spec_s + 20.0)     # unsettled: all of it


def test_wire_checks_count_bounds_nan_and_moves_faster_than_their_spacing_allows():
    t = np.arange(0.0, 10.0, 0.1)
    u = np.full(t.size, 0.3)
    u[20:] = 0.34            # +0.04 at 2.0 s after 2 s at rest: 0.02/s allowed -> ok
    ok = wire_checks(t, u, 0.0, 1.0, 0.02)
    assert (ok.changes, ok.bound_violations, ok.rate_violations) == (1, 0, 0)
    u[21:] = 0.38            # another +0.04 only 0.1 s later: a violation
    bad = wire_checks(t, u, 0.0, 1.0, 0.02)
    assert bad.rate_violations == 1 and bad.max_rate_used == pytest.approx(0.4)
    u[50] = 1.2
    u[60] = math.nan
    worse = wire_checks(t, u, 0.0, 1.0, 0.02)
    assert worse.bound_violations == 2


def test_a_window_start_does_not_make_a_move_look_fast():
    t = np.arange(0.0, 10.0, 0.1)
    u = np.full(t.size, 6.0)
    u[51:] = 6.09              # 0.09 after 5.1 s at rest: fine at 0.1/s
    assert wire_checks(t, u, 2.0, 10.0, 0.1, t_from_s=5.0).rate_violations == 0
    assert wire_checks(t, u, 2.0, 10.0, 0.1, t_from_s=5.0).changes == 1


def test_wire_checks_allow_the_stamp_quantum_of_a_recorded_run_only_when_asked():
    # a recorded command stamped 0.1 s after the previous one may have been sent up to
    # 0.2 s after it (the recorder stamps with the step it was published in)
    t = np.array([0.0, 1.0, 1.1])
    u = np.array([0.30, 0.32, 0.324])       # +0.004 in 0.1 s at 0.02/s: 0.002 allowed
    assert wire_checks(t, u, 0.0, 1.0, 0.02).rate_violations == 1
    assert wire_checks(t, u, 0.0, 1.0, 0.02, quantum_s=0.1).rate_violations == 0
    u[2] = 0.326                            # 0.006: more than 0.02 * (0.1 + 0.1)
    assert wire_checks(t, u, 0.0, 1.0, 0.02, quantum_s=0.1).rate_violations == 1
