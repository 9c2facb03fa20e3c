"""Measurement guard: NaN/band/timeout as before, flat-line (frozen) and rate-of-change checks."""
import math

import numpy as np
import pytest

from tse_mpc.measurement_guard import GuardResult, GuardSettings, KINDS, MeasurementGuard

TM = ('melt_temperature',)
TM_PM = ('melt_temperature', 'melt_pressure')


def tm_guard(fault_timeout_s=5.0, **kwargs):
    """A T_m-only guard, band 100..350 degC, in degC."""
    return MeasurementGuard(GuardSettings((100.0,), (350.0,), fault_timeout_s, **kwargs), TM,
                            units=('degC',))


def feed(guard, values, times):
    """``check`` every (value, time); the results."""
    return [guard.check(np.array([v]), t) for v, t in zip(values, times)]


class OldGuard:
    """The guard before the flat-line and rate checks, verbatim (the reference)."""

    def __init__(self, settings, names):
        self.settings = settings
        self.names = tuple(names)
        self._lo = np.asarray(settings.plausible_min)
        self._hi = np.asarray(settings.plausible_max)
        self._invalid_since = [None] * len(names)

    def reset(self):
        self._invalid_since = [None] * len(self.names)

    def check(self, y, time_s):
        finite = np.isfinite(y)
        with np.errstate(invalid='ignore'):
            inside = finite & (y >= self._lo) & (y <= self._hi)
        reasons = []
        fault = False
        for i, ok in enumerate(inside):
            if ok:
                self._invalid_since[i] = None
                continue
            since = self._invalid_since[i]
            if since is None or time_s < since:
                since = self._invalid_since[i] = time_s
            age = time_s - since
            why = 'missing/NaN' if not finite[i] else \
                f'{y[i]:.6g} outside [{self._lo[i]:g}, {self._hi[i]:g}]'
            if age > self.settings.fault_timeout_s:
                fault = True
                reasons.append(f'{self.names[i]} {why} for {age:.1f} s '
                               f'(> {self.settings.fault_timeout_s:g} s)')
            else:
                reasons.append(f'{self.names[i]} {why}')
        return inside, fault, tuple(reasons)


def random_sequence(rng: np.random.Generator, n: int):
    """(y, time, reset?) for [T_m, P_m]: random walks with repeats (bit-identical runs),
    jumps, NaN, inf, out-of-band values and band edges; time steps of 0.1 s, now and then 0,
    2-10 s or backwards; a reset now and then."""
    lo, hi = np.array([100.0, 0.0]), np.array([350.0, 5000.0])
    y = np.array([211.0, 1000.0]) + np.cumsum(rng.normal(0.0, [0.05, 3.0], (n, 2)), axis=0)
    r = rng.random((n, 2))
    y = np.where((r >= 0.15) & (r < 0.25), rng.uniform(lo, hi, (n, 2)), y)      # jumps
    y = np.where((r >= 0.25) & (r < 0.32), np.nan, y)
    y = np.where((r >= 0.32) & (r < 0.35), rng.choice([np.inf, -np.inf], (n, 2)), y)
    edges = np.stack([lo - 1.0, hi + 1e-9, lo, hi])[rng.integers(0, 4, n)]
    y = np.where((r >= 0.35) & (r < 0.42), edges, y)
    for k in range(1, n):
        y[k] = np.where(r[k] < 0.15, y[k - 1], y[k])                   # repeats
    for k in np.flatnonzero(rng.random(n) < 0.01):                     # invalid bursts
        y[k:k + rng.integers(5, 40), rng.integers(0, 2)] = rng.choice([np.nan, 400.0, -1.0])
    u = rng.random(n)
    dt = np.where(u < 0.8, 0.1, np.where(u < 0.85, 0.0, np.where(
        u < 0.95, rng.uniform(2.0, 10.0, n), -rng.uniform(0.1, 20.0, n))))
    return zip(y, np.cumsum(dt).tolist(), (rng.random(n) < 0.01).tolist())


# ------------------------------------------------------------------ settings
def test_new_checks_are_off_by_default_one_entry_per_output():
    s = GuardSettings()
    assert s.flatline_timeout_s == s.max_rate_per_s == (0.0, 0.0)
    assert s.flatline_band == s.rate_noise_allowance == (0.0, 0.0)
    one = GuardSettings((100.0,), (350.0,), 10.0)              # the positional call
    assert one.flatline_timeout_s == one.max_rate_per_s == (0.0,)
    assert one.fault_timeout_s == 10.0


def test_settings_take_lists_and_store_float_tuples():
    s = GuardSettings([100, 0], [350, 5000], 5, flatline_timeout_s=[30, 30],
                      flatline_band=np.array([0.0, 0.5]), max_rate_per_s=[5, 2000],
                      rate_noise_allowance=[1, 0])
    assert s.flatline_timeout_s == (30.0, 30.0) and s.flatline_band == (0.0, 0.5)
    assert s.max_rate_per_s == (5.0, 2000.0) and s.rate_noise_allowance == (1.0, 0.0)
    assert all(isinstance(v, float) for v in s.max_rate_per_s)


@pytest.mark.parametrize('kwargs, match', [
    ({'flatline_timeout_s': (30.0,)}, r'flatline_timeout_s: 1 values for 2 outputs'),
    ({'flatline_band': (0.0, 0.0, 0.0)}, r'flatline_band: 3 values for 2 outputs'),
    ({'max_rate_per_s': (5.0, -1.0)}, r'max_rate_per_s: output 1: must be finite and >= 0'),
    ({'max_rate_per_s': (math.inf, 0.0)}, r'max_rate_per_s: output 0: .*0 switches the check'),
    ({'flatline_timeout_s': (math.nan, 0.0)}, r'flatline_timeout_s: output 0: must be finite'),
    ({'rate_noise_allowance': (0.0, -0.1)}, r'rate_noise_allowance: output 1: must be finite'),
    ({'flatline_band': (math.inf, 0.0)}, r'flatline_band: output 0: must be finite'),
    ({'flatline_timeout_s': 30.0}, r'flatline_timeout_s: expected a sequence of 2 numbers'),
    ({'max_rate_per_s': ('fast', 1.0)}, r'max_rate_per_s: expected a sequence of 2 numbers'),
    ({'rate_noise_allowance': 'abc'}, r'rate_noise_allowance: expected a sequence of 2'),
])
def test_bad_settings_are_refused_with_the_field_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GuardSettings(**kwargs)


def test_guard_refuses_units_of_the_wrong_length():
    with pytest.raises(ValueError, match=r'units: 1 entries for 2 outputs'):
        MeasurementGuard(GuardSettings(), TM_PM, units=('degC',))


# ------------------------------------------------------- unchanged with the defaults
@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('extra', [
    {},
    # bands and allowances without their timeouts/rates switch nothing on
    {'flatline_band': (0.5, 5.0), 'rate_noise_allowance': (1.0, 10.0)},
])
def test_with_the_checks_off_results_are_those_of_the_old_guard(seed, extra):
    rng = np.random.default_rng(seed)
    settings = GuardSettings(fault_timeout_s=float(rng.uniform(0.0, 1.0)), **extra)
    new, old = MeasurementGuard(settings, TM_PM), OldGuard(settings, TM_PM)
    faults = invalid = 0
    for y, t, reset in random_sequence(rng, 3000):
        if reset:
            new.reset()
            old.reset()
        got, (valid, fault, reasons) = new.check(y, t), old.check(y, t)
        assert got.valid.dtype == valid.dtype and got.valid.shape == valid.shape
        np.testing.assert_array_equal(got.valid, valid)
        assert got.fault == fault and got.reasons == reasons
        assert all(k in KINDS for k in got.kinds)
        assert [k == 'ok' for k in got.kinds] == valid.tolist()
        faults += fault
        invalid += int(np.sum(~valid))
    assert faults > 100 and invalid > 800                      # the sequence exercised them


def test_result_fields_keep_their_order_and_kinds_default():
    r = GuardResult(np.array([True]), False, ())
    assert r.kinds == ()
    g = tm_guard()
    assert g.check(np.array([np.nan]), 0.0).kinds == ('nan',)
    assert g.check(np.array([400.0]), 0.1).kinds == ('band',)
    assert g.check(np.array([211.0]), 0.2).kinds == ('ok',)


# ------------------------------------------------------------------ flat line
def test_frozen_is_detected_after_the_timeout_and_not_before():
    g = tm_guard(fault_timeout_s=1e6, flatline_timeout_s=(30.0,))
    times = np.arange(0, 601) * 0.1                                   # 60 s at 10 Hz
    out = feed(g, [211.0] * len(times), times)
    valid = np.array([r.valid[0] for r in out])
    assert valid[times <= 30.0 + 1e-9].all()
    assert not valid[times > 30.0 + 1e-9].any()
    first = out[int(np.argmax(~valid))]
    assert first.kinds == ('frozen',)
    assert first.reasons == ('melt_temperature frozen at 211 for 30.1 s (> 30 s)',)
    assert out[-1].reasons == ('melt_temperature frozen at 211 for 60.0 s (> 30 s)',)


def test_frozen_feeds_the_fault_timer():
    g = tm_guard(fault_timeout_s=5.0, flatline_timeout_s=(30.0,))
    out = feed(g, [211.0] * 41, np.arange(41.0))                     # 1 Hz, 40 s
    assert [r.fault for r in out] == [False] * 37 + [True] * 4     # invalid from 31 s, > 5 s
    assert out[-1].reasons == ('melt_temperature frozen at 211 for 40.0 s (> 30 s), invalid '
                               'for 9.0 s (> 5 s)',)


def test_frozen_ends_on_the_first_sample_out_of_the_band():
    g = tm_guard(flatline_timeout_s=(10.0,), flatline_band=(0.2,))
    out = feed(g, [211.0, 211.15, 210.85, 211.2, 210.8], [0.0, 5.0, 11.0, 12.0, 13.0])
    assert [r.kinds[0] for r in out] == ['ok', 'ok', 'frozen', 'frozen', 'frozen']
    back = g.check(np.array([211.25]), 14.0)                        # 0.25 > band from 211.0
    assert back.valid[0] and back.kinds == ('ok',)
    # a new run starts there: frozen again only 10 s later
    out = feed(g, [211.25] * 11, np.arange(15.0, 26.0))
    assert [r.valid[0] for r in out] == [True] * 10 + [False]


def test_noise_above_the_band_is_never_frozen():
    rng = np.random.default_rng(7)
    g = tm_guard(flatline_timeout_s=(30.0,), flatline_band=(0.05,))
    times = np.arange(0, 12000) * 0.1                                # 20 min at 10 Hz
    y = 211.0 + rng.normal(0.0, 0.1, times.size)                    # sigma twice the band
    assert all(r.valid[0] for r in feed(g, y, times))
    # a drift faster than band / timeout leaves any band in time, noise-free too
    g = tm_guard(flatline_timeout_s=(30.0,), flatline_band=(0.2,))
    assert all(r.valid[0] for r in feed(g, 211.0 + 0.01 * times, times))


def test_noise_free_steady_state_reads_as_frozen():
    """The caveat: a deterministic simulation at steady state is bit-identical."""
    g = tm_guard(flatline_timeout_s=(30.0,))
    assert not feed(g, [211.0] * 32, np.arange(32.0))[-1].valid[0]


def test_nan_does_not_end_a_run():
    g = tm_guard(fault_timeout_s=1e6, flatline_timeout_s=(30.0,))
    feed(g, [211.0] * 21, np.arange(21.0))
    assert feed(g, [math.nan] * 9, np.arange(21.0, 30.0))[-1].kinds == ('nan',)
    out = feed(g, [211.0, 211.0], [30.0, 31.0])
    assert [r.kinds[0] for r in out] == ['ok', 'frozen']


def test_flat_line_is_per_output():
    s = GuardSettings(flatline_timeout_s=(30.0, 0.0))
    g = MeasurementGuard(s, TM_PM)
    r = feed_two(g, [(211.0, 1000.0)] * 32, np.arange(32.0))[-1]
    assert r.valid.tolist() == [False, True] and r.kinds == ('frozen', 'ok')


def feed_two(guard, values, times):
    return [guard.check(np.array(v, dtype=float), t) for v, t in zip(values, times)]


# ------------------------------------------------------------------ rate of change
def test_a_jump_is_latched_while_the_level_stays_and_faults_after_the_timeout():
    g = tm_guard(fault_timeout_s=5.0, max_rate_per_s=(5.0,))
    times = np.arange(0, 701) * 0.1                                   # 10 Hz
    values = np.where(times < 10.0 - 1e-9, 211.0, 300.0)              # 60 s at 300 degC
    out = feed(g, values, times)
    jumped = times >= 10.0 - 1e-9
    assert all(r.valid[0] for r, j in zip(out, jumped) if not j)
    assert not any(r.valid[0] for r, j in zip(out, jumped) if j)
    assert {r.kinds[0] for r, j in zip(out, jumped) if j} == {'jump'}
    first = out[int(np.argmax(jumped))]
    assert first.reasons == ('melt_temperature jumped 211.0 -> 300.0 '
                             '(890 degC/s > 5 degC/s)',)
    fault = np.array([r.fault for r in out])
    np.testing.assert_array_equal(fault, jumped & (times - times[100] > 5.0))
    assert out[-1].reasons[0].startswith('melt_temperature jumped 211.0 -> 300.0 (890 degC/s '
                                         '> 5 degC/s) 60.0 s ago, now 300.0 (latched')
    assert out[-1].reasons[0].endswith('invalid for 60.0 s (> 5 s)')
    assert g.latched == (True,)


def test_the_latch_ignores_a_slow_approach_and_clears_when_the_sensor_comes_back():
    g = tm_guard(max_rate_per_s=(5.0,))
    feed(g, [211.0, 211.0], [0.0, 1.0])
    assert feed(g, [300.0], [2.0])[0].kinds == ('jump',)
    # creeping back at an allowed rate is not a return: 2 degC/s for 40 s
    out = feed(g, 300.0 - 2.0 * np.arange(1, 41), np.arange(3.0, 43.0))
    assert not any(r.valid[0] for r in out)                          # 220 at the end
    back = g.check(np.array([214.5]), 43.0)       # within 5 degC/s * 1 s of 211.0: back
    assert back.valid[0] and back.kinds == ('ok',) and g.latched == (False,)
    # the new reference is 214.5: a jump from there latches again
    assert not g.check(np.array([230.0]), 44.0).valid[0]


def test_return_window_is_one_sample_of_motion_plus_the_allowance():
    g = tm_guard(max_rate_per_s=(5.0,), rate_noise_allowance=(0.5,))
    feed(g, [211.0, 300.0, 300.0], [0.0, 0.1, 0.2])
    assert not g.check(np.array([212.1]), 0.3).valid[0]             # > 0.5 + 5 * 0.1
    assert g.check(np.array([211.9]), 0.4).valid[0]


def test_reset_unlatches_and_accepts_the_level_as_it_is():
    g = tm_guard(max_rate_per_s=(5.0,))
    out = feed(g, [211.0, 300.0, 300.0], [0.0, 0.1, 0.2])
    assert [r.valid[0] for r in out] == [True, False, False]
    g.reset()
    assert g.latched == (False,)
    out = feed(g, [300.0, 300.4], [0.3, 0.4])
    assert [r.valid[0] for r in out] == [True, True]


def test_nan_and_band_samples_while_latched_keep_the_latch():
    g = tm_guard(max_rate_per_s=(5.0,))
    out = feed(g, [211.0, 300.0, math.nan, 400.0, 300.0], [0.0, 1.0, 2.0, 3.0, 4.0])
    assert [r.kinds[0] for r in out] == ['ok', 'jump', 'nan', 'band', 'jump']


@pytest.mark.parametrize('dt', [0.1, 1.0, 4.0])
def test_a_fast_but_allowed_ramp_is_never_rejected(dt):
    rng = np.random.default_rng(3)
    g = tm_guard(max_rate_per_s=(5.0,), rate_noise_allowance=(0.3,))
    times = np.cumsum(rng.uniform(0.5, 1.5, 2000) * dt)              # jittery sample time
    ramp = 150.0 + 4.9 * (times - times[0])                           # 4.9 degC/s ...
    ramp = np.minimum(ramp, 340.0) + rng.uniform(-0.15, 0.15, times.size)  # ... with noise
    out = feed(g, ramp, times)
    assert all(r.valid[0] for r in out)
    assert not any(r.fault for r in out)


def test_a_die_blockage_step_on_the_pressure_is_accepted():
    g = MeasurementGuard(GuardSettings(max_rate_per_s=(5.0, 2000.0)), TM_PM)
    values = [(211.0, 1000.0)] * 10 + [(211.0, 1100.0)] * 10          # +100 psi at once
    out = feed_two(g, values, np.arange(20) * 0.1)                     # at 10 Hz
    assert all(r.valid.all() for r in out)


def test_the_allowance_grows_over_a_gap_of_nan():
    g = tm_guard(fault_timeout_s=1e6, max_rate_per_s=(5.0,))
    g.check(np.array([211.0]), 0.0)
    feed(g, [math.nan] * 10, np.arange(1.0, 11.0))
    assert g.check(np.array([260.0]), 11.0).valid[0]                 # 49 <= 5 * 11
    g = tm_guard(fault_timeout_s=1e6, max_rate_per_s=(5.0,))
    g.check(np.array([211.0]), 0.0)
    feed(g, [math.nan] * 10, np.arange(1.0, 11.0))
    assert g.check(np.array([270.0]), 11.0).kinds == ('jump',)       # 59 > 55


def test_a_freeze_then_a_jump_is_caught():
    g = tm_guard(fault_timeout_s=1e6, flatline_timeout_s=(30.0,), max_rate_per_s=(5.0,))
    out = feed(g, [211.0] * 60, np.arange(60.0))
    assert out[-1].kinds == ('frozen',)
    assert g.check(np.array([300.0]), 60.0).kinds == ('jump',)


def test_coming_back_from_a_freeze_at_steady_state_is_valid():
    g = tm_guard(flatline_timeout_s=(30.0,), max_rate_per_s=(5.0,))
    feed(g, [211.0] * 60, np.arange(60.0))
    r = g.check(np.array([211.4]), 60.0)
    assert r.valid[0] and r.kinds == ('ok',) and not r.fault


def test_a_jump_on_one_output_leaves_the_other_valid():
    g = MeasurementGuard(GuardSettings(max_rate_per_s=(5.0, 2000.0)), TM_PM,
                         units=('degC', 'psi'))
    r = feed_two(g, [(211.0, 1000.0), (300.0, 1001.0)], [0.0, 0.1])[-1]
    assert r.valid.tolist() == [False, True] and r.kinds == ('jump', 'ok')
    assert r.reasons == ('melt_temperature jumped 211.0 -> 300.0 (890 degC/s > 5 degC/s)',)


def test_units_are_optional_in_the_message():
    g = MeasurementGuard(GuardSettings((100.0,), (350.0,), 5.0, max_rate_per_s=(5.0,)), TM)
    r = feed(g, [211.0, 300.0], [0.0, 0.1])[-1]
    assert r.reasons == ('melt_temperature jumped 211.0 -> 300.0 (890/s > 5/s)',)


def test_two_samples_at_the_same_time_may_differ_by_the_allowance_only():
    g = tm_guard(max_rate_per_s=(5.0,), rate_noise_allowance=(0.2,))
    assert [r.valid[0] for r in feed(g, [211.0, 211.2], [1.0, 1.0])] == [True, True]
    r = g.check(np.array([211.5]), 1.0)
    assert r.kinds == ('jump',) and '(inf degC/s > 5 degC/s)' in r.reasons[0]


def test_a_clock_going_back_restarts_runs_and_keeps_latches():
    g = tm_guard(flatline_timeout_s=(30.0,), max_rate_per_s=(5.0,))
    feed(g, [211.0] * 29, np.arange(29.0))
    out = feed(g, [211.0] * 30, np.arange(0.0, 30.0))                # clock back to 0
    assert all(r.valid[0] for r in out)                               # run restarted at 0
    assert not g.check(np.array([211.0]), 31.0).valid[0]
    g = tm_guard(max_rate_per_s=(5.0,))
    feed(g, [211.0, 300.0], [10.0, 11.0])
    r = g.check(np.array([300.0]), 0.0)
    assert r.kinds == ('jump',) and '211.0 -> 300.0 (89 degC/s > 5 degC/s)' in r.reasons[0]
    assert g.check(np.array([211.0]), 1.0).valid[0]                  # and it comes back
