"""The simulated MI lab: container windows, delays, the log mean, repeatability, determinism."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_bringup.lab_result import LabResult
from tse_sim.lab_samples import LabSample, LabSampler

DT = 0.1


def _drive(lab, t_end, mi=lambda t: 2.0, eta=lambda t: 1300.0, t0=0.0):
    """Step ``lab`` at 10 Hz from t0 to t_end; return (started samples, results as popped)."""
    started, results = [], []
    for k in range(int(round((t_end - t0) / DT)) + 1):
        t = round(t0 + k * DT, 9)
        started += lab.step(t, mi(t), eta(t))
        results += [(t, r) for r in lab.pop_ready(t)]
    return started, results


def test_scheduled_containers_report_their_window_after_the_delay():
    lab = LabSampler(interval_s=1800.0, delay_s=1200.0, container_s=50.0,
                     repeatability_pct=0.0, viscosity_repeatability_pct=0.0)
    assert lab.next_scheduled_s == 1800.0
    started, results = _drive(lab, 5000.0)
    assert [(s.start_s, s.end_s, s.ready_s, s.on_demand) for s in started] == [
        (1800.0, 1850.0, 3050.0, False), (3600.0, 3650.0, 4850.0, False)]
    assert [t for t, _ in results] == [3050.0, 4850.0]       # ready 20 min after the window
    r = results[0][1]
    assert isinstance(r, LabResult)
    assert (r.sample_start_s, r.sample_end_s) == (1800.0, 1850.0)
    assert r.melt_index_g_10min == pytest.approx(2.0, rel=1e-12)
    assert r.viscosity_pa_s == pytest.approx(1300.0, rel=1e-12)
    assert lab.samples_taken == 2 and lab.results_delivered == 2 and lab.pending == 0


def test_the_result_is_the_mean_of_ln_mi_over_the_window():
    lab = LabSampler(interval_s=0.0, delay_s=0.0, container_s=10.0, repeatability_pct=0.0,
                     viscosity_repeatability_pct=0.0)

    def mi(t):          # a ramp in ln MI inside the window, and something else outside
        return math.exp(0.1 * (t - 100.0)) if t >= 100.0 - 1e-9 else 50.0

    _drive(lab, 99.9)
    s = lab.request(99.9)
    assert (s.start_s, s.end_s, s.ready_s, s.on_demand) == (99.9, 109.9, 109.9, True)
    _, results = _drive(lab, 130.0, mi=mi, eta=lambda t: 1e3 * mi(t) ** -0.5, t0=100.0)
    assert len(results) == 1
    t_ready, r = results[0]
    assert t_ready == pytest.approx(109.9)
    times = np.round(np.arange(100.0, 109.9 + 1e-9, DT), 9)     # samples after the request
    assert r.melt_index_g_10min == pytest.approx(math.exp(np.mean(0.1 * (times - 100.0))),
                                                 rel=1e-12)
    assert r.melt_index_g_10min < np.mean([mi(t) for t in times])   # log mean < arithmetic
    assert r.viscosity_pa_s == pytest.approx(1e3 * r.melt_index_g_10min ** -0.5, rel=1e-12)


def test_repeatability_is_a_two_sigma_band_and_results_are_deterministic():
    def results(seed, n=400):
        lab = LabSampler(interval_s=1.0, delay_s=0.0, container_s=1.0,
                         rng=np.random.default_rng(seed))
        _, res = _drive(lab, float(n) + 1.0)
        return np.array([[r.melt_index_g_10min, r.viscosity_pa_s] for _, r in res])

    a = results(3)
    assert len(a) >= 400
    rel = np.log(a / np.array([2.0, 1300.0]))
    np.testing.assert_allclose(rel.std(axis=0), [0.015, 0.010], rtol=0.12)
    assert np.mean(np.abs(rel[:, 0]) <= 0.03) == pytest.approx(0.954, abs=0.04)   # +-3 %
    np.testing.assert_array_equal(results(3), a)
    assert not np.array_equal(results(4), a)


def test_interval_zero_is_on_demand_only_and_requests_can_overlap():
    lab = LabSampler(interval_s=0.0, delay_s=5.0, container_s=2.0, max_open=2)
    assert lab.next_scheduled_s is None
    started, _ = _drive(lab, 100.0)
    assert started == [] and lab.pending == 0
    s1 = lab.request(100.0)
    lab.step(100.5, 2.0, 1300.0)
    s2 = lab.request(100.5)
    assert [s.start_s for s in lab.filling] == [100.0, 100.5]
    with pytest.raises(RuntimeError, match='2 containers are filling already'):
        lab.request(100.5)
    assert lab.pending == 2
    _, res = _drive(lab, 120.0, t0=100.6)
    assert [(t, r.sample_start_s, r.sample_end_s) for t, r in res] == [
        (pytest.approx(s1.ready_s), 100.0, 102.0), (pytest.approx(s2.ready_s), 100.5, 102.5)]
    assert lab.pending == 0


def test_missing_values_are_skipped_and_an_empty_container_reports_nan():
    lab = LabSampler(interval_s=0.0, delay_s=0.0, container_s=1.0, repeatability_pct=0.0,
                     viscosity_repeatability_pct=0.0)
    lab.request(0.0)
    for k, (mi, eta) in enumerate([(2.0, None), (math.nan, 1000.0), (None, -1.0), (4.0, 1000.0),
                                   (0.0, math.inf)] * 2):
        lab.step(round(0.1 * (k + 1), 9), mi, eta)
    lab.step(1.1, 2.0, 1000.0)
    (r,) = lab.pop_ready(1.1)
    assert r.melt_index_g_10min == pytest.approx(math.sqrt(8.0))   # 2, 4, 2, 4: log mean
    assert r.viscosity_pa_s == pytest.approx(1000.0)
    lab.request(2.0)
    for k in range(12):
        lab.step(2.0 + 0.1 * (k + 1), None, None)
    (r,) = lab.pop_ready(10.0)
    assert math.isnan(r.melt_index_g_10min) and math.isnan(r.viscosity_pa_s)


def test_a_time_jump_closes_the_window_and_skips_missed_slots():
    lab = LabSampler(interval_s=100.0, delay_s=10.0, container_s=5.0)
    lab.step(99.0, 2.0, 1300.0)
    (s,) = lab.step(100.0, 2.0, 1300.0)
    assert (s.start_s, s.end_s) == (100.0, 105.0)
    assert lab.step(450.0, 3.0, 1300.0)[0].start_s == 450.0     # one container, not three
    assert lab.next_scheduled_s == 500.0
    assert lab.pop_ready(1000.0)[0].sample_start_s == 100.0
    lab.step(460.0, None, None)                   # past its end: the 450 s container closes
    res = lab.pop_ready(1000.0)
    assert [(r.sample_start_s, r.sample_end_s) for r in res] == [(450.0, 455.0)]
    assert res[0].melt_index_g_10min == pytest.approx(3.0, rel=0.1)   # only the 450 s sample
    assert lab.pop_ready(2000.0) == []


def test_sample_to_dict_for_the_event_log():
    s = LabSample(1.0, 51.0, 1251.0, True)
    assert s.to_dict() == {'sample_start_s': 1.0, 'sample_end_s': 51.0, 'ready_s': 1251.0,
                           'on_demand': True}


@pytest.mark.parametrize('kwargs, match', [
    (dict(interval_s=-1.0), r'interval_s must be in \[0.0'),
    (dict(interval_s=math.nan), 'interval_s must be a finite number'),
    (dict(interval_s=30.0), 'interval_s must be 0 .* or >= container_s'),
    (dict(delay_s=math.inf), 'delay_s must be a finite number'),
    (dict(delay_s=-5.0), r'delay_s must be in'),
    (dict(container_s=0.0), r'container_s must be in \(0.0'),
    (dict(container_s='50'), 'container_s must be a finite number'),
    (dict(repeatability_pct=-1.0), 'repeatability_pct must be in'),
    (dict(repeatability_pct=80.0), 'repeatability_pct must be in'),
    (dict(viscosity_repeatability_pct=True), 'viscosity_repeatability_pct must be a finite'),
    (dict(max_open=0), 'max_open must be an integer >= 1'),
])
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LabSampler(**kwargs)


def test_bad_rng_and_times_are_refused():
    with pytest.raises(TypeError, match='rng must be a numpy.random.Generator'):
        LabSampler(rng=42)  # type: ignore[arg-type]
    lab = LabSampler()
    lab.step(10.0, 2.0, 1300.0)
    with pytest.raises(ValueError, match='before the last step'):
        lab.step(9.0, 2.0, 1300.0)
    with pytest.raises(ValueError, match='before the last step'):
        lab.request(5.0)
    for bad in (math.nan, math.inf, 'now', None):
        with pytest.raises(ValueError, match='t must be a finite time'):
            lab.step(bad, 2.0, 1300.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match='t must be finite'):
        lab.pop_ready(math.nan)
