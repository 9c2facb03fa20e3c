"""Excitation design: eq. 4.9, sample-time rule, RBS, PRBS, steps and stairs."""

import math

import numpy as np
import pytest

from tse_ident import excitation_design as xd


def test_sample_time_rule_thesis_values():
    # tau_p(P_m) = 10 s -> 0.5 .. 1 s; t_s = 1 s was chosen (sec. 4.5.3)
    assert xd.sample_time_bounds(10.0) == (0.5, 1.0)
    assert xd.sample_time_ok(10.0, 1.0)
    assert xd.sample_time_ok(16.0, 1.0)
    assert not xd.sample_time_ok(10.0, 2.0)
    assert not xd.sample_time_ok(50.0, 1.0)


def test_eq_4_9_brackets_the_thesis_band_edges():
    lo, hi = xd.upper_band_range(10.0, 1.0)      # screw speed design: 0.08 chosen
    np.testing.assert_allclose([lo, hi], [2 / (10 * math.pi), 3 / (10 * math.pi)])
    assert lo <= 0.08 <= hi
    lo, hi = xd.upper_band_range(16.0, 1.0)      # feed design: 0.06 chosen (K ~ 3)
    assert lo <= 0.06 <= hi * 1.01
    np.testing.assert_allclose(xd.upper_band_edge(10.0, 1.0, 2.5), 0.25 / math.pi)


@pytest.mark.parametrize('kwargs,match', [
    ({'tau_p': 10.0, 'ts': 1.0, 'k': 1.5}, 'k must be in'),
    ({'tau_p': -1.0, 'ts': 1.0}, 'tau_p must be'),
    ({'tau_p': 1.0, 'ts': 5.0}, 'too long'),
])
def test_band_edge_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        xd.upper_band_edge(**kwargs)


def test_rbs_levels_band_and_seed():
    seq = xd.rbs(4096, (0.0, 0.2), (120.0, 160.0), 60.0, rng=np.random.default_rng(3))
    v = np.asarray(seq.values)
    assert set(np.unique(v)) == {120.0, 160.0}
    x = (v - v.mean()) / v.std()
    p = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(v.size) * 2
    assert p[f <= 0.2].sum() / p.sum() > 0.75   # a clipped band-limited signal
    assert p[f <= 0.2].mean() > 10 * p[f > 0.5].mean()
    again = xd.rbs(4096, (0.0, 0.2), (120.0, 160.0), 60.0, rng=np.random.default_rng(3))
    assert again.values == seq.values
    assert seq.duration_s == 4096 * 60.0
    assert seq.design['band'] == [0.0, 0.2]


def test_rbs_band_changes_switching_rate():
    def switches(band):
        s = xd.rbs(2000, band, (0, 1), 1.0, rng=np.random.default_rng(0))
        return np.count_nonzero(np.diff(s.values))
    assert switches((0.0, 0.05)) < switches((0.0, 0.5)) / 4


@pytest.mark.parametrize('kwargs,match', [
    ({'band': (0.0, 1.5)}, 'band must satisfy'),
    ({'band': (0.3, 0.2)}, 'band must satisfy'),
    ({'levels': (5.0, 5.0)}, 'low < high'),
    ({'levels': (1.0,)}, 'levels must be'),
    ({'n_values': 1}, 'n_values'),
])
def test_rbs_errors(kwargs, match):
    args = {'n_values': 100, 'band': (0.0, 0.1), 'levels': (0.0, 1.0), 'hold_s': 1.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        xd.rbs(rng=np.random.default_rng(0), **args)


@pytest.mark.parametrize('n', range(2, 13))
def test_prbs_is_maximum_length(n):
    s = xd.prbs(n, (-1.0, 1.0), 1.0)
    v = np.asarray(s.values)
    period = 2 ** n - 1
    assert v.size == period
    assert np.sum(v > 0) == 2 ** (n - 1)            # one more 1 than 0
    # circular autocorrelation of an m-sequence: N at lag 0, -1 elsewhere
    r = np.array([np.dot(v, np.roll(v, k)) for k in range(1, min(period, 40))])
    np.testing.assert_allclose(r, -1.0)


def test_prbs_clock_period_and_periods():
    s = xd.prbs(5, (4.0, 8.0), 30.0, clock_period=3, n_periods=2,
                rng=np.random.default_rng(1))
    v = np.asarray(s.values)
    assert v.size == 31 * 3 * 2
    np.testing.assert_array_equal(v[:93], v[93:])
    assert np.all(v.reshape(-1, 3) == v.reshape(-1, 3)[:, :1])
    with pytest.raises(ValueError, match='n_bits'):
        xd.prbs(1, (0, 1), 1.0)


def test_steps_step_test_and_stairs():
    assert xd.step_test(6.0, 2.0, 600.0).values == (6.0, 8.0, 6.0, 4.0, 6.0)
    assert xd.step_test(6.0, 2.0, 600.0, both_directions=False).values == (6.0, 8.0, 6.0)
    assert xd.stairs(6.0, 1.0, 2, 600.0).values == (6, 7, 8, 7, 6, 5, 4, 5, 6)
    assert xd.stairs(140.0, 10.0, 2, 600.0).values == (140, 150, 160, 150, 140, 130, 120,
                                                       130, 140)
    assert xd.steps([1, 2, 3], 5.0).values == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match='step must be positive'):
        xd.stairs(6.0, 0.0, 2, 1.0)


def test_sequence_value_at_sample_and_json():
    s = xd.steps([1.0, 2.0, 3.0], 10.0, unit='rpm', channel='drive/screw_speed/command')
    assert [s.value_at(t) for t in (0.0, 9.99, 10.0, 25.0, 1e6)] == [1, 1, 2, 3, 3]
    np.testing.assert_array_equal(s.sample(5.0), [1, 1, 2, 2, 3, 3])
    back = xd.ExcitationSequence.from_json(s.to_json())
    assert back == s
    with pytest.raises(ValueError, match='outside'):
        s.check_bounds(1.5, 3.0)
    with pytest.raises(ValueError, match='hold_s'):
        xd.steps([1.0], 0.0)
    with pytest.raises(ValueError, match='finite'):
        xd.steps([1.0, math.nan], 1.0)
