"""Grade-change planner: limits on the trajectory, least off-spec, prediction, refusals."""
import math

import numpy as np
import pytest

from tse_mpc.blend_model import BlendModel, GRADE_30, GRADE_70
from tse_mpc.grade_transition import (naive_transition, plan_transition, score_off_spec,
                                      setpoint_trajectory, TransitionInfeasible)

M = BlendModel()
CHANGES = [(GRADE_30, GRADE_70), (GRADE_70, GRADE_30)]


def check_limits(plan, lo=0.0, hi=1.0, rate=0.02):
    """Every sample within the bounds, every move (the first from w_from) within the rate."""
    w = plan.blend
    assert np.all(w >= lo - 1e-12) and np.all(w <= hi + 1e-12)
    moves = np.diff(np.r_[plan.w_prev, w])
    assert np.max(np.abs(moves)) <= rate * plan.ts_s + 1e-9
    assert w[-1] == plan.w_to


def check_prediction(plan, model=M, history=()):
    """The plan's prediction is the model's, and holding w_to keeps it in the band for good."""
    n = len(history)
    ln = math.log(plan.mi_from) + model.gain * (
        model.die_blend(np.r_[history, plan.blend], plan.ts_s, plan.feed_kg_h,
                        initial=plan.w_from)[n:] - plan.w_from)
    np.testing.assert_allclose(plan.predicted_ln_mi, ln, atol=1e-12)
    longer = np.r_[history, plan.blend, np.full(2000, plan.w_to)]
    mi = model.die_mi(longer, plan.ts_s, plan.feed_kg_h, initial=plan.w_from)[n:]
    mi = mi * plan.mi_from / model.mi(plan.w_from)
    n_end = int(plan.off_spec.literal_s / plan.ts_s)
    dev = np.log(mi[n_end:] / plan.mi_to)
    assert np.all(dev >= math.log1p(-plan.band) - 1e-12)
    assert np.all(dev <= math.log1p(plan.band) + 1e-12)
    assert n_end == 0 or not (math.log1p(-plan.band) <= math.log(mi[n_end - 1] / plan.mi_to)
                              <= math.log1p(plan.band))


@pytest.fixture(scope='module')
def plans():
    return {c: (plan_transition(M, *c), naive_transition(M, *c)) for c in CHANGES}


@pytest.mark.parametrize('change', CHANGES, ids=['30->70', '70->30'])
def test_plan_beats_the_naive_step_by_30_percent(plans, change):
    plan, naive = plans[change]
    o, n = plan.off_spec, naive.off_spec
    print(f'\n{change[0]:.0%} -> {change[1]:.0%} HDPE1 (MI {plan.mi_from:.3f} -> '
          f'{plan.mi_to:.3f}), 6 kg/h, +-5 %, 0.02 /s: off-spec naive {n.duration_s:.0f} s '
          f'({n.mass_kg * 1e3:.0f} g), planned {o.duration_s:.0f} s ({o.mass_kg * 1e3:.0f} g),'
          f' -{1 - o.duration_s / n.duration_s:.0%}; literal naive {n.literal_s:.0f} s, '
          f'planned {o.literal_s:.0f} s; {plan.n_lp} LPs in {plan.solve_time_s * 1e3:.0f} ms')
    assert o.duration_s <= 0.7 * n.duration_s
    assert o.literal_s < n.literal_s
    assert o.mass_kg == pytest.approx(o.duration_s * 6.0 / 3600.0)
    assert plan.method == 'lp' and naive.method == 'step'
    check_limits(plan)
    check_limits(naive)
    check_prediction(plan)
    check_prediction(naive)


@pytest.mark.parametrize('change', CHANGES, ids=['30->70', '70->30'])
def test_plan_takes_under_half_a_second(plans, change):
    assert plans[change][0].solve_time_s < 0.5


def test_naive_step_is_a_step_at_the_rate_limit(plans):
    naive = plans[CHANGES[0]][1]
    np.testing.assert_allclose(naive.blend[:20], np.minimum(0.3 + 0.04 * np.arange(1, 21), 0.7))
    assert naive.off_spec.start_s > 30.0           # nothing reaches the die before the dead time


def test_target_by_melt_index_is_the_same_plan():
    by_w = plan_transition(M, 0.3, 0.7)
    by_mi = plan_transition(M, 0.3, mi_to=M.mi(0.7))
    assert by_mi.w_to == pytest.approx(0.7, abs=1e-12)
    np.testing.assert_allclose(by_mi.blend, by_w.blend, atol=1e-6)


def test_increments_from_a_measured_mi_cancel_a_model_offset():
    plan = plan_transition(M, 0.3, mi_from=2.0, mi_to=3.5)
    assert plan.w_to == pytest.approx(0.3 + math.log(3.5 / 2.0) / M.gain)
    assert plan.predicted_mi[0] == pytest.approx(2.0)
    assert plan.predicted_mi[-1] == pytest.approx(3.5, rel=0.01 * 0.05)
    check_prediction(plan)


@pytest.mark.parametrize('bounds, rate, feed', [((0.2, 0.85), 0.01, 6.0), ((0.0, 1.0), 0.05,
                                                                           6.0),
                                                ((0.0, 1.0), 0.02, 12.0),
                                                ((0.1, 0.9), 0.02, 3.0)])
def test_limits_hold_on_other_bounds_rates_and_feeds(bounds, rate, feed):
    for a, b in CHANGES:
        plan = plan_transition(M, a, b, bounds=bounds, rate_per_s=rate, feed_kg_h=feed)
        naive = naive_transition(M, a, b, bounds=bounds, rate_per_s=rate, feed_kg_h=feed)
        check_limits(plan, *bounds, rate)
        check_prediction(plan)
        assert plan.off_spec.duration_s < naive.off_spec.duration_s


def test_a_change_during_a_change_counts_the_material_on_its_way(plans):
    first = plans[CHANGES[0]][0]
    history = first.blend[:20]                       # 40 s into 30 -> 70 %: blend at the top
    assert history[-1] == 1.0
    back = plan_transition(M, 0.3, 0.3, history=history)
    naive = naive_transition(M, 0.3, 0.3, history=history)
    assert back.w_prev == 1.0 and back.w_from == 0.3
    check_limits(back)
    check_limits(naive)
    check_prediction(back, history=history)
    check_prediction(naive, history=history)
    # the material on its way makes the die leave the band for a while whatever the plan
    print(f'\nback to 30 % 40 s into 30 -> 70 %: in the band again after '
          f'{back.off_spec.literal_s:.0f} s (naive step {naive.off_spec.literal_s:.0f} s)')
    assert back.off_spec.literal_s < naive.off_spec.literal_s
    assert back.blend.min() < 0.3                    # it undershoots to meet the material
    with pytest.raises(TransitionInfeasible, match='history'):
        plan_transition(M, 0.3, 0.3, history=[0.5, math.nan])
    with pytest.raises(TransitionInfeasible, match='history'):
        plan_transition(M, 0.3, 0.3, history=[1.5])


def test_a_faster_feed_shortens_the_transition():
    slow = plan_transition(M, 0.3, 0.7, feed_kg_h=4.0).off_spec
    fast = plan_transition(M, 0.3, 0.7, feed_kg_h=12.0).off_spec
    assert fast.duration_s < slow.duration_s and fast.literal_s < slow.literal_s


def test_unrestricted_optimum_is_no_worse_but_swings_the_blend():
    mono = plan_transition(M, 0.3, 0.7)
    free = plan_transition(M, 0.3, 0.7, monotone=False)
    print(f'\n30 -> 70 %: monotone plan {mono.off_spec.duration_s:.0f} s off-spec, literal '
          f'{mono.off_spec.literal_s:.0f} s; unrestricted {free.off_spec.duration_s:.0f} s, '
          f'literal {free.off_spec.literal_s:.0f} s, lowest blend {free.blend.min():.3f}')
    assert free.off_spec.duration_s <= mono.off_spec.duration_s
    assert np.all(mono.blend >= 0.3 - 1e-12) and free.blend.min() < 0.3
    check_limits(free)


def test_band_margin_keeps_the_prediction_inside_the_narrow_band():
    plan = plan_transition(M, 0.3, 0.7, band_margin=0.8)
    naive = naive_transition(M, 0.3, 0.7)
    ln = plan.predicted_ln_mi
    dev = ln - math.log(plan.mi_to)
    new = (dev >= math.log1p(-0.01) - 1e-9) & (dev <= math.log1p(0.01) + 1e-9)
    # once inside the +-1 % band it stays there
    first = int(np.argmax(new))
    assert np.all(new[first:])
    assert plan.off_spec.duration_s <= 0.7 * naive.off_spec.duration_s


def test_small_change_inside_both_bands_is_never_off_spec():
    plan = plan_transition(M, 0.3, 0.31)
    assert plan.off_spec.duration_s == 0.0 and math.isnan(plan.off_spec.start_s)
    check_limits(plan)
    same = plan_transition(M, 0.3, 0.3)
    assert same.off_spec.duration_s == 0.0 and same.blend.tolist() == [0.3]


def test_setpoint_trajectory_follows_the_material(plans):
    plan = plans[CHANGES[0]][0]
    tm = setpoint_trajectory(plan, 211.0, 208.0)     # T_m falls as the MI rises
    assert tm.shape == plan.times_s.shape
    assert tm[0] == 211.0 and tm[-1] == pytest.approx(208.0, abs=3.0 * 0.01)
    k0 = int(math.ceil(30.0 / plan.ts_s))
    assert np.all(tm[:k0] == 211.0)                  # nothing changes before the dead time
    np.testing.assert_allclose((tm - 211.0) / -3.0, plan.progress)
    with pytest.raises(ValueError, match='finite'):
        setpoint_trajectory(plan, math.nan, 208.0)


def test_score_off_spec_counts_samples_in_neither_band():
    mi = np.array([1.0, 1.0, 1.06, 1.5, 1.9, 2.0, 2.0, 2.11, 2.0])
    s = score_off_spec(mi, 1.0, 2.0, 0.05, 2.0, 3.6)
    assert (s.duration_s, s.start_s, s.end_s, s.literal_s) == (8.0, 4.0, 16.0, 16.0)
    assert s.mass_kg == pytest.approx(8.0 * 3.6 / 3600.0)
    never = score_off_spec(np.array([1.0, 1.5]), 1.0, 2.0, 0.05, 2.0, 3.6)
    assert never.literal_s == math.inf


@pytest.mark.parametrize('args, kwargs, match', [
    ((0.3, 1.2), {}, r'needs the blend 1\.2.*outside the bounds \[0, 1\]'),
    ((0.3,), {'mi_to': 6.0}, r'target MI 6 g/10 min needs the blend 1\.1.*not reachable'),
    ((0.3, 0.9), {'bounds': (0.2, 0.8)}, r'outside the bounds \[0\.2, 0\.8\]'),
    ((0.1, 0.5), {'bounds': (0.2, 0.8)}, r'start blend 0\.1 lies outside the bounds'),
    ((0.3,), {}, 'exactly one of w_to'),
    ((0.3, 0.7), {'mi_to': 3.0}, 'exactly one of w_to'),
    ((0.3, math.nan), {}, 'w_to: must be finite'),
    ((math.inf, 0.7), {}, 'w_from: must be finite'),
    ((0.3, 0.7), {'rate_per_s': 0.0}, 'rate_per_s'),
    ((0.3, 0.7), {'ts_s': -2.0}, 'ts_s'),
    ((0.3, 0.7), {'feed_kg_h': 0.0}, 'feed_kg_h'),
    ((0.3, 0.7), {'band': 0.6}, 'band'),
    ((0.3, 0.7), {'band_margin': 1.0}, 'band_margin'),
    ((0.3, 0.7), {'bounds': (0.8, 0.2)}, 'bounds'),
    ((0.3, 0.7), {'bounds': (0.0,)}, 'bounds'),
    ((0.3, 0.7), {'mi_from': -1.0}, 'mi_from'),
    ((0.3, '0.7'), {}, 'expected a number'),
])
def test_infeasible_or_invalid_requests_are_refused(args, kwargs, match):
    with pytest.raises(TransitionInfeasible, match=match):
        plan_transition(M, *args, **kwargs)
    if 'band_margin' not in kwargs:
        with pytest.raises(TransitionInfeasible, match=match):
            naive_transition(M, *args, **kwargs)


def test_refusal_is_a_value_error_and_needs_a_model():
    assert issubclass(TransitionInfeasible, ValueError)
    with pytest.raises(TransitionInfeasible, match='BlendModel'):
        plan_transition(None, 0.3, 0.7)
