"""EWMA filter (eq. 4.10-4.12): alpha rule, recursion, initialisation, NaN hold, reset."""
import math

import numpy as np
import pytest
import scipy.signal as ss

from tse_mpc.ewma import alpha_from_time_constant, EwmaFilter, EwmaSettings, THESIS_ALPHA


@pytest.mark.parametrize('tau_f, ts, expected', [
    (8.0, 0.1, 0.1 / 8.1),      # thesis: residence 98 s -> tau_f 8 s -> alpha ~ 0.012 at 10 Hz
    (0.0, 0.1, 1.0),
    (1.0, 1.0, 0.5),
    (3.2333333333333334, 0.1, 0.03),
])
def test_alpha_from_time_constant(tau_f, ts, expected):
    assert alpha_from_time_constant(tau_f, ts) == pytest.approx(expected, rel=1e-12)
    assert EwmaSettings(tau_f_s=tau_f, sample_time_s=ts).effective_alpha == \
        pytest.approx(expected, rel=1e-12)


def test_thesis_defaults():
    assert THESIS_ALPHA['die/melt_pressure'] == 0.03
    assert THESIS_ALPHA['die/melt_temperature'] == 1.0
    assert alpha_from_time_constant(8.0, 0.1) == pytest.approx(0.012, abs=5e-4)


@pytest.mark.parametrize('kwargs, match', [
    (dict(), 'give exactly one'),
    (dict(alpha=0.1, tau_f_s=1.0), 'give exactly one'),
    (dict(alpha=0.0), r'alpha: must be in \(0, 1\]'),
    (dict(alpha=1.5), r'alpha: must be in \(0, 1\]'),
    (dict(alpha=float('nan')), r'alpha: must be in \(0, 1\]'),
    (dict(tau_f_s=-1.0), 'tau_f_s: must be finite and >= 0'),
    (dict(tau_f_s=1.0, sample_time_s=0.0), 'sample_time_s: must be finite and > 0'),
])
def test_settings_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EwmaSettings(**kwargs)


def test_initialises_on_first_sample_then_matches_lfilter():
    """Recursion checked against scipy.signal.lfilter with the same initial state."""
    rng = np.random.default_rng(7)
    x = 350.0 + rng.normal(0, 10, 500)
    alpha = 0.03
    f = EwmaFilter(alpha)
    assert not f.initialised and math.isnan(f.value)
    out = np.array([f.step(v).value for v in x])
    assert out[0] == x[0]
    # y(k) = a x(k) + (1 - a) y(k-1), y(0) = x(0): lfilter on x[1:] with zi = (1 - a) x(0)
    ref, _ = ss.lfilter([alpha], [1.0, alpha - 1.0], x[1:], zi=[(1 - alpha) * x[0]])
    np.testing.assert_allclose(out[1:], ref, rtol=1e-13)


def test_step_response_is_geometric():
    f = EwmaFilter(0.1)
    f.step(0.0)
    n = np.arange(1, 40)
    out = np.array([f.step(1.0).value for _ in n])
    np.testing.assert_allclose(out, 1.0 - 0.9 ** n, rtol=1e-12)


def test_alpha_one_passes_through():
    f = EwmaFilter(1.0)
    values = [211.0, 212.5, 209.0]
    assert [f.step(v).value for v in values] == values


@pytest.mark.parametrize('bad', [float('nan'), float('inf'), -float('inf'), None, 'x'])
def test_bad_sample_holds_output_and_does_not_poison(bad):
    x = [350.0, 352.0, 348.0, 351.0, 355.0]
    clean, dirty = EwmaFilter(0.2), EwmaFilter(0.2)
    for v in x[:3]:
        clean.step(v)
        dirty.step(v)
    held = dirty.value
    res = dirty.step(bad)
    assert not res.accepted and res.value == held and 'output held' in res.reason
    assert dirty.rejected == 1
    for v in x[3:]:
        assert dirty.step(v).value == clean.step(v).value


def test_bad_first_sample_leaves_filter_uninitialised():
    f = EwmaFilter(0.5)
    assert math.isnan(f.step(float('nan')).value)
    assert f.step(10.0).value == 10.0


def test_valid_range_rejects_outliers():
    f = EwmaFilter(0.5, valid_range=(0.0, 5000.0))
    f.step(350.0)
    res = f.step(-20.0)
    assert not res.accepted and res.value == 350.0 and 'outside' in res.reason
    with pytest.raises(ValueError, match='valid_range: need low < high'):
        EwmaFilter(0.5, valid_range=(5.0, 1.0))


def test_reset_reinitialises_on_next_sample():
    f = EwmaFilter(0.03)
    for v in (350.0, 360.0):
        f.step(v)
    f.reset()
    assert not f.initialised and f.last_stamp is None
    assert f.step(400.0).value == 400.0


def test_alpha_changes_live_keeping_state():
    f = EwmaFilter(0.5)
    f.step(0.0)
    f.step(1.0)                       # 0.5
    f.set_alpha(0.25)
    assert f.step(1.0).value == pytest.approx(0.5 + 0.25 * 0.5)
    with pytest.raises(ValueError, match='alpha: must be in'):
        f.set_alpha(0.0)
    assert f.alpha == 0.25


def test_staleness_from_stamps():
    f = EwmaFilter(0.5)
    assert f.is_stale(0.0, 1.0)                  # never received
    f.step(1.0, stamp_s=10.0)
    assert not f.is_stale(10.9, 1.0)
    assert f.is_stale(11.1, 1.0)
    f.step(float('nan'), stamp_s=11.5)           # rejected samples do not refresh
    assert f.is_stale(11.6, 1.0)
