"""Monte-Carlo robustness (tse_mpc.robustness): draws, rejection, the LTI plant, fractions."""
from __future__ import annotations

import numpy as np
import pytest

from tse_mpc import robustness as rb
from tse_mpc.model_file import load_model_file

# tse-ident fit --save of the simulator's screw-speed RBS (bench_robustness make-fit):
# ARMAX(2,2,2,1) of T_m on N^1.8, the plant part with its covariance (c's left out).
FIT = {
    'structure': 'armax', 'ts': 1.0, 'nk': 1,
    'A': [1.0, -1.0585, 0.07528], 'B': [0.0, -5.689e-05, 7.980e-05], 'F': [1.0],
    'C': [1.0, -0.2619, -0.2851], 'D': [1.0],
    'parameter_names': ['a1', 'a2', 'b1', 'b2', 'c1', 'c2'],
    'covariance': (np.diag([0.0505, 0.0496, 7.15e-6, 8e-6, 0.049, 0.021]) ** 2).tolist(),
    'input': 'drive/screw_speed', 'output': 'die/melt_temperature',
    'metadata': {'pipeline': {'transform': {'kind': 'power', 'exponent': 1.8}}},
}


@pytest.fixture(scope='module')
def nominal():
    return load_model_file('thesis_ch6')


def _channel(den, cov, num=(0.0, 0.5)):
    return rb.UncertainChannel('melt_pressure', 'feed_rate', 1.0, num, den,
                               free=(('den', 1), ('num', 1)), names=('a1', 'b1'),
                               covariance=np.asarray(cov))


def test_draws_reproduce_mean_and_covariance():
    cov = np.array([[4e-4, -1.5e-4], [-1.5e-4, 1e-3]])
    ch = _channel((1.0, -0.5), cov)
    draws = rb.draw_plants([ch], 4000, np.random.default_rng(1))
    theta = np.array([d.theta[ch.label] for d in draws])
    assert all(d.kept for d in draws)
    np.testing.assert_allclose(theta.mean(axis=0), [-0.5, 0.5], atol=4 * np.sqrt(1e-3 / 4000))
    np.testing.assert_allclose(np.cov(theta.T), cov, rtol=0.08, atol=2e-5)


def test_fit_json_keeps_the_plant_part_and_its_correlations():
    fit = dict(FIT, covariance=(np.diag([0.05, 0.05, 7e-6, 8e-6, 0.05, 0.02]) ** 2).tolist())
    fit['covariance'][0][1] = fit['covariance'][1][0] = -0.9 * 0.05 * 0.05
    (ch,) = rb.channels_from_fit(fit)
    assert (ch.output, ch.input, ch.names) == ('melt_temperature', 'screw_speed',
                                               ('a1', 'a2', 'b1', 'b2'))
    assert ch.covariance[0, 1] == pytest.approx(-0.9 * 0.05 * 0.05)
    np.testing.assert_allclose(ch.mean, [-1.0585, 0.07528, -5.689e-05, 7.98e-05])
    assert ch.gain() == pytest.approx((7.98e-05 - 5.689e-05) / (1 - 1.0585 + 0.07528))


def test_fit_without_covariance_or_other_transform_is_refused(nominal):
    with pytest.raises(ValueError, match='no covariance'):
        rb.channels_from_fit(dict(FIT, covariance=None))
    bad = dict(FIT, metadata={'pipeline': {'transform': {'kind': 'identity'}}})
    import json
    from pathlib import Path
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / 'fit.json'
        p.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match='input transform'):
            rb.load_uncertainty([p], nominal)


def test_unstable_draws_are_rejected_and_counted():
    ch = _channel((1.0, -0.97), [[1e-4, 0.0], [0.0, 1e-6]])
    draws = rb.draw_plants([ch], 400, np.random.default_rng(3))
    a1 = np.array([d.theta[ch.label][0] for d in draws])
    rejected = [d for d in draws if not d.kept]
    assert len(draws) == 400                               # never dropped
    assert len(rejected) == int(np.sum(a1 <= -1.0)) > 0    # pole at -a1 outside the circle
    assert all('pole radius' in d.rejected for d in rejected)
    s = rb.summarise([{'draw': d.index, 'rejected': d.rejected, 'targets_met': {'x': True}}
                      for d in draws])
    assert s['rejected_unstable'] == len(rejected) and s['ran'] == 400 - len(rejected)
    assert s['targets']['x']['fraction'] == 1.0


def test_all_unstable_runs_nothing_and_reports_it(nominal):
    ch = _channel((1.0, -1.2), [[1e-8, 0.0], [0.0, 1e-8]])
    res = rb.run_robustness(nominal, [ch], rb.SCENARIOS['tm_step'], 3)
    assert res.summary['rejected_unstable'] == 3 and res.summary['ran'] == 0
    assert res.summary['all_targets'] == {'met': 0, 'of': 0, 'fraction': None}


def test_lti_plant_reaches_the_channel_gains_and_holds_a_slow_channel(nominal):
    plant = rb.LtiPlant(nominal, noise_std=(0.0, 0.0))
    plant.reset()
    for _ in range(4500):                                  # 450 s of F 6 -> 7 kg/h
        m = plant.step(rb.PlantCommands(140.0, 7.0))
    assert m.die_melt_pressure_psi - 350.0 == pytest.approx(0.6405 / 0.01437, rel=1e-3)
    assert m.die_melt_temperature_c - 211.0 == pytest.approx(9.7e-4 / 0.002571, rel=3e-2)
    # a 2 s channel changes only every 20 steps, its input delayed by its own dead time
    spec = rb.plant_spec(nominal, [rb.UncertainChannel(
        'melt_temperature', 'feed_rate', 2.0, (0.0, 1.0), (1.0, -0.5), (('num', 1),), ('b1',),
        [[0.0]], delay_s=4.0)])
    plant = rb.LtiPlant(spec, noise_std=(0.0, 0.0))
    y = [plant.step(rb.PlantCommands(140.0, 7.0)).die_melt_temperature_c for _ in range(100)]
    # y[k] is measured at (k + 1) * 0.1 s: the step reaches T_m at 6 s (2 s of b1, 4 s dead)
    assert y[58] == 211.0 and y[59] == pytest.approx(212.0)
    assert len(set(y[59:79])) == 1 and y[79] == pytest.approx(212.5)


def test_nominal_loop_meets_the_scenario_targets(nominal):
    sc = rb.LoopScenario('tm_step', 300.0, 5.0, ((120.0, 212.0, 350.0),))
    plant = rb.LtiPlant(nominal)
    m = rb.run_scenario_loop(plant, rb.make_controller('mpc', nominal), sc)
    assert m['targets_met'] == {'T_m_within_0.2_in_300s': True,
                                'P_m_moves_less_than_noise': True, 'zero_violations': True}
    assert m['inputs']['N']['setpoint']['samples'] > 2500    # counted on what the plant held
    assert m['sim_s'] == pytest.approx(300.0)


def test_large_covariance_fails_targets_in_some_draws(nominal):
    chans = rb.channels_from_fit(FIT)
    sc = rb.LoopScenario('tm_step', 300.0, 5.0, ((120.0, 212.0, 350.0),))
    tight = rb.run_robustness(nominal, chans, sc, 2, seed=0, scale=0.0)
    assert tight.summary['all_targets']['fraction'] == 1.0
    wide = rb.run_robustness(nominal, chans, sc, 6, seed=0, scale=6.0)
    s = wide.summary
    assert s['draws'] == 6 and s['failed'] == 0
    assert s['ran'] + s['rejected_unstable'] == 6 and s['ran'] >= 3
    assert s['targets']['T_m_within_0.2_in_300s']['fraction'] < 1.0
    assert s['all_targets']['fraction'] < 1.0
