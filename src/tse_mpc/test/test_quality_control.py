"""MI loop: SIMC tuning, bumpless AUTO, no wind-up, tracking, hold, grade-change plans."""
import dataclasses
import math
import re

import numpy as np
import pytest

from tse_mpc.actuator_supervision import FollowSettings
from tse_mpc.blend_model import BlendModel, GRADE_30, GRADE_70
from tse_mpc.control_move import Level, Mode
from tse_mpc.grade_transition import score_off_spec
from tse_mpc.quality_control import QualityController, QualitySettings, tune_simc

M = BlendModel()
TS = 2.0
K = math.log(4.9 / 1.2)


class Line:
    """Test line: the feeders hold the blend commanded; the die MI follows a BlendModel."""

    def __init__(self, truth=M, w0=GRADE_30, feed=6.0):
        self.truth, self.w0, self.feed = truth, w0, feed
        self.applied: list[float] = []     # blend on [t_k, t_k+1)

    @property
    def blend(self) -> float:
        return self.applied[-1] if self.applied else self.w0

    def mi(self, k: int) -> float:
        arr = np.array(self.applied[:k] + [self.blend])
        return float(self.truth.die_mi(arr, TS, self.feed, initial=self.w0)[k])


def run(ctrl, line, k0, n, mi=None, blend=None, ok=True, events=None):
    """Steps k0 .. k0+n-1; checks the limits on every command sent; returns the moves."""
    s = ctrl.settings
    moves = []
    for k in range(k0, k0 + n):
        if events and k in events:
            events[k]()
        prev = ctrl.last_command
        y = line.mi(k) if mi is None else mi
        b = line.blend if blend is None else blend
        mv = ctrl.step(k * TS, y, ok, b, line.feed)
        if mv.send:
            assert s.blend_min - 1e-12 <= mv.command <= s.blend_max + 1e-12 or \
                mv.status == 'returning'
            if prev is not None:
                assert abs(mv.command - prev) <= s.rate_per_s * TS + 1e-12, (k, mv)
        line.applied.append(mv.command if mv.send else line.blend)
        moves.append(mv)
    return moves


def auto_at(line, settings=None, sp=None, model=M):
    """MANUAL for steps 0-2, AUTO from step 3 (its bumpless first command); next step: 4."""
    ctrl = QualityController(model, settings, setpoint_mi=sp or line.truth.mi(line.w0))
    run(ctrl, line, 0, 3)
    assert ctrl.set_auto(True, line.blend)[0]
    assert run(ctrl, line, 3, 1)[0].command == line.w0
    return ctrl


# -- tuning and settings ------------------------------------------------------------------
def test_simc_tuning_on_the_half_rule_fopdt():
    t = tune_simc(M)
    assert (t.fopdt.theta_s, t.fopdt.tau_s, t.tau_c_s) == (47.0, 51.0, 47.0)
    assert t.kc == pytest.approx(51.0 / (K * 94.0)) and t.kc == pytest.approx(0.3857, abs=1e-4)
    assert t.tau_i_s == 51.0 and t.tau_i_at(3.0) == 102.0 and t.tau_i_at(12.0) == 25.5
    slow = tune_simc(M, 94.0)
    assert slow.kc == pytest.approx(51.0 / (K * 141.0)) and slow.tau_i_s == 51.0
    explicit = tune_simc(M, kc=0.2, tau_i_s=80.0)
    assert (explicit.kc, explicit.tau_i_s) == (0.2, 80.0)


@pytest.mark.parametrize('kwargs, match', [
    ({'tau_c_s': 0.0}, 'tau_c_s'), ({'tau_c_s': -5.0}, 'tau_c_s'),
    ({'tau_c_s': math.nan}, 'tau_c_s'), ({'kc': -0.1}, 'sign'), ({'kc': 0.0}, 'non-zero'),
    ({'tau_i_s': 0.0}, 'tau_i_s'), ({'tau_i_s': math.inf}, 'tau_i_s')])
def test_bad_tuning_is_refused(kwargs, match):
    tau_c = kwargs.pop('tau_c_s', None)
    with pytest.raises(ValueError, match=match):
        tune_simc(M, tau_c, **kwargs)


@pytest.mark.parametrize('kwargs, match', [
    ({'ts_s': 0.0}, 'ts_s'), ({'ts_s': math.nan}, 'ts_s'),
    ({'blend_min': 0.6, 'blend_max': 0.4}, 'blend_min'), ({'blend_max': 1.2}, 'blend_min'),
    ({'rate_per_s': 0.0}, 'rate_per_s'), ({'band': 0.0}, 'band'), ({'band': 0.5}, 'band'),
    ({'band_margin': 1.0}, 'band_margin'), ({'threshold': 0.0}, 'threshold'),
    ({'fault_timeout_s': -1.0}, 'fault_timeout_s'), ({'planned': 1}, 'planned'),
    ({'follow': None}, 'follow'), ({'rate_per_s': '0.1'}, 'number')])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        QualitySettings(**kwargs)


# -- MANUAL / AUTO ------------------------------------------------------------------------
def test_manual_tracks_the_measured_blend_and_sends_nothing():
    ctrl = QualityController(M)
    mv = ctrl.step(0.0, 1.83, True, math.nan, 6.0)
    assert (mv.status, mv.send, mv.level) == ('waiting', False, Level.WARN)
    for k, b in enumerate((0.42, 0.43, 0.41)):
        mv = ctrl.step(TS * (k + 1), 2.5, True, b, 6.0)
        assert (mv.status, mv.send, mv.command, mv.mode) == ('manual', False, b, Mode.MANUAL)
    assert ctrl.last_command is None


def test_auto_starts_bumpless_from_the_measured_blend():
    line = Line(w0=0.42)
    ctrl = QualityController(M, setpoint_mi=3.0)         # a large error: 3.0 vs MI(0.42)
    run(ctrl, line, 0, 3)
    ok, message = ctrl.set_auto(True, 0.42)
    assert ok and message == 'AUTO from the measured blend 0.42'
    first, second = run(ctrl, line, 3, 2)
    assert first.send and first.command == 0.42 and first.feedback == 0.0
    assert second.send and 0.0 < second.command - 0.42 <= 0.02 * TS + 1e-12
    assert ctrl.set_auto(True, 0.5) == (True, 'already in auto')


@pytest.mark.parametrize('blend, match', [(math.nan, 'no valid measured blend'),
                                          (None, 'no valid measured blend'),
                                          (1.5, 'no valid measured blend'),
                                          (0.1, r'outside the bounds \[0.2, 0.8\]')])
def test_auto_is_refused_without_a_usable_blend(blend, match):
    ctrl = QualityController(M, QualitySettings(blend_min=0.2, blend_max=0.8))
    ok, message = ctrl.set_auto(True, blend)
    assert not ok and ctrl.mode is Mode.MANUAL
    assert re.search(match, message), message


# -- anti-windup ----------------------------------------------------------------------------
def test_no_windup_at_a_bound_and_recovery_within_one_sample():
    s = QualitySettings(blend_max=0.8)
    line = Line(w0=0.6)
    ctrl = QualityController(M, s, setpoint_mi=3.5)
    run(ctrl, line, 0, 2)
    ctrl.set_auto(True, 0.6)
    moves = run(ctrl, line, 2, 80, mi=1.5)               # the MI stays far too low
    at_bound = [mv for mv in moves if mv.command == 0.8]
    assert len(at_bound) > 60
    for mv in at_bound:
        assert mv.feedback == pytest.approx(0.8 - mv.feedforward)  # nothing beyond the bound
        assert math.isfinite(mv.feedback)
    reverse = run(ctrl, line, 82, 1, mi=4.5)[0]          # the error reverses
    assert reverse.command < 0.8


# -- tracking -------------------------------------------------------------------------------
def test_stalled_feeder_drops_to_tracking_without_windup():
    line = Line(w0=0.3)
    ctrl = auto_at(line)
    ctrl.set_setpoint(M.mi(GRADE_70))                     # the plan ramps at 0.04 per step
    moves = run(ctrl, line, 4, 20, blend=0.3)             # the feeders stay at 0.3
    codes = [mv.status for mv in moves]
    first = codes.index('tracking')
    off = next(i for i, mv in enumerate(moves) if mv.command - 0.3 > 0.05 + 0.04)
    # the lagged command leaves the tolerance by step `off`; 10 s later the loop lets go
    assert off + 10.0 / TS <= first <= off + 10.0 / TS + 2, codes
    trk = moves[first]
    assert (trk.send, trk.level, trk.mode) == (False, Level.ERROR, Mode.MANUAL)
    assert 'does not follow its command' in trk.message
    assert all(not mv.send and mv.status == 'tracking' for mv in moves[first:])
    assert all(mv.command == 0.3 for mv in moves[first:])          # tracks the measured
    assert max(mv.command for mv in moves[:first]) <= 0.3 + 0.04 * first + 1e-12
    assert ctrl.tracking_reason and ctrl.plan is None and ctrl.set_auto(True, 0.3)[0]
    assert run(ctrl, line, 24, 1, blend=0.3)[0].command == 0.3     # bumpless again
    assert ctrl.tracking_reason is None


# -- hold -----------------------------------------------------------------------------------
@pytest.mark.parametrize('mi, ok', [(math.nan, True), (math.inf, True), (-1.0, True),
                                    (0.0, True), (1.9, False)])
def test_invalid_mi_holds_the_feedback_then_resumes_without_kick(mi, ok):
    s = QualitySettings(fault_timeout_s=10.0)
    line = Line(w0=0.3)
    ctrl = auto_at(line, settings=s, sp=1.9)             # plain feedback: +3.8 % error
    run(ctrl, line, 4, 2)
    held_at = ctrl.last_command
    moves = run(ctrl, line, 6, 8, mi=mi, ok=ok)
    assert all(mv.command == held_at and mv.status == 'hold_measurement' for mv in moves)
    assert moves[0].level == Level.WARN and moves[-1].level == Level.ERROR
    assert 'feedback held' in moves[0].message
    y = line.mi(14)
    resumed = run(ctrl, line, 14, 1)[0]
    integral = ctrl.tuning.kc * TS / ctrl.tuning.tau_i_s * math.log(1.9 / y)
    assert resumed.status == 'ok'
    assert resumed.command - held_at == pytest.approx(integral, rel=1e-9)   # no P kick


def test_hold_during_a_grade_change_plays_the_plan_on():
    line = Line(w0=GRADE_30)
    ctrl = auto_at(line)
    ctrl.set_setpoint(M.mi(GRADE_70))
    run(ctrl, line, 4, 5)
    plan = ctrl.plan
    assert plan is not None
    moves = run(ctrl, line, 9, 10, mi=math.nan)
    assert all(mv.status == 'hold_measurement' for mv in moves)
    assert 'plays on' in moves[0].message
    np.testing.assert_allclose([mv.command for mv in moves], plan.blend[5:15], atol=1e-9)


# -- grade changes --------------------------------------------------------------------------
@pytest.mark.parametrize('w_from, w_to', [(GRADE_30, GRADE_70), (GRADE_70, GRADE_30)],
                         ids=['30->70', '70->30'])
def test_grade_change_plays_the_plan_with_a_perfect_model(w_from, w_to):
    line = Line(w0=w_from)
    ctrl = auto_at(line)
    events = {5: lambda: ctrl.set_setpoint(M.mi(w_to))}
    moves = run(ctrl, line, 4, 1 + 200, events=events)
    plan = ctrl.last_plan
    assert plan is not None and plan.method == 'lp'
    n = plan.times_s.size
    during = moves[1:1 + n]
    assert all(mv.status == 'transition' for mv in during[:-1])
    np.testing.assert_allclose([mv.command for mv in during], plan.blend, atol=1e-9)
    assert max(abs(mv.feedback) for mv in during) < 1e-9     # the feedback has nothing to do
    np.testing.assert_allclose([mv.reference_mi for mv in during], plan.predicted_mi)
    after = moves[1 + n:]
    assert after[0].status == 'ok' and after[0].reference_mi == ctrl.setpoint
    measured = [line.mi(k) for k in range(5, 5 + 200)]
    got = score_off_spec(measured, M.mi(w_from), M.mi(w_to), 0.05, TS, 6.0)
    print(f'\nclosed loop {w_from:.0%} -> {w_to:.0%}, perfect model: off-spec '
          f'{got.duration_s:.0f} s (plan predicted {plan.off_spec.duration_s:.0f} s, naive '
          f'{ctrl.last_naive.off_spec.duration_s:.0f} s), literal {got.literal_s:.0f} s')
    assert got.duration_s == plan.off_spec.duration_s
    assert 'grade change' in ctrl.plan_message and 'naive step' in ctrl.plan_message


def test_planning_off_plays_the_naive_step():
    line = Line(w0=GRADE_30)
    ctrl = auto_at(line, settings=QualitySettings(planned=False))
    ctrl.set_setpoint(M.mi(GRADE_70))
    moves = run(ctrl, line, 4, 30)
    assert ctrl.last_plan.method == 'step'
    np.testing.assert_allclose([mv.command for mv in moves[:12]],
                               np.minimum(0.3 + 0.04 * np.arange(1, 13), 0.7), atol=1e-9)


@pytest.mark.parametrize('w_from, w_to', [(GRADE_30, GRADE_70), (GRADE_70, GRADE_30)],
                         ids=['30->70', '70->30'])
def test_feedback_corrects_a_wrong_model_and_the_plan_still_wins(w_from, w_to):
    truth = BlendModel(mi1_g_10min=4.4)                  # the line's HDPE1 is not 4.9
    out = {}
    for planned in (True, False):
        line = Line(truth, w0=w_from)
        ctrl = auto_at(line, settings=QualitySettings(planned=planned))
        target = M.mi(w_to)
        run(ctrl, line, 4, 299, events={5: lambda c=ctrl, m=target: c.set_setpoint(m)})
        measured = [line.mi(k) for k in range(5, 303)]
        out[planned] = score_off_spec(measured, truth.mi(w_from), target, 0.05, TS, 6.0)
        assert line.mi(303) == pytest.approx(target, rel=0.002)   # the feedback got there
        assert abs(line.blend - truth.blend_of_mi(target)) < 0.003
    print(f'\nclosed loop {w_from:.0%} -> {w_to:.0%} on a line with MI(HDPE1) = 4.4: off-spec '
          f'planned {out[True].duration_s:.0f} s, naive {out[False].duration_s:.0f} s')
    assert out[True].duration_s <= 0.7 * out[False].duration_s


def test_small_setpoint_change_is_a_plain_step():
    line = Line(w0=GRADE_30)
    ctrl = auto_at(line)
    ctrl.set_setpoint(M.mi(GRADE_30) * 1.03)
    mv = run(ctrl, line, 4, 1)[0]
    assert ctrl.plan is None and ctrl.last_plan is None and mv.status == 'ok'
    assert mv.command > GRADE_30


def test_setpoint_change_during_a_plan_replans_with_the_material_on_its_way():
    line = Line(w0=GRADE_30)
    ctrl = auto_at(line)
    ctrl.set_setpoint(M.mi(GRADE_70))
    run(ctrl, line, 4, 20)                        # the blend is at its top: 20 samples in
    first = ctrl.plan
    played = first.blend[19]
    assert played == 1.0 and ctrl.last_command == pytest.approx(1.0, abs=1e-12)
    ctrl.set_setpoint(M.mi(GRADE_30))             # back: a small change of the reference
    moves = run(ctrl, line, 24, 260)
    plan = ctrl.last_plan
    assert plan is not first and plan.w_prev == played and plan.w_from == GRADE_30
    assert moves[0].status == 'transition' and 're-planned' in moves[0].message
    # with a perfect model the line follows the new plan's prediction, the first plan's
    # material on its way included, and the feedback has nothing to do
    measured = [line.mi(k) for k in range(24, 24 + plan.times_s.size)]
    np.testing.assert_allclose(measured, plan.predicted_mi, rtol=1e-9)
    assert max(abs(mv.feedback) for mv in moves[:plan.times_s.size]) < 1e-9
    # after it the reference is the set-point (within 1 % of the band of the prediction)
    assert max(abs(mv.feedback) for mv in moves) < 0.01 * 0.05
    assert line.mi(284) == pytest.approx(M.mi(GRADE_30), rel=1e-3)


def test_unplannable_change_falls_back_to_feedback():
    line = Line(w0=0.95)
    ctrl = auto_at(line, sp=4.0)                  # the line makes less than the model says
    ctrl.set_setpoint(4.9)                        # +0.144 of blend from 0.95: beyond 1
    mv = run(ctrl, line, 4, 1)[0]
    assert ctrl.plan is None and mv.level == Level.WARN and mv.status == 'ok'
    assert 'not planned' in mv.message and 'outside the bounds' in mv.message
    assert mv.command > 0.95


@pytest.mark.parametrize('mi, match', [(math.nan, 'finite'), (math.inf, 'finite'),
                                       (0.0, 'positive'), (-1.0, 'positive'),
                                       (6.0, r'outside what the blend can reach: 1\.2\.\.4\.9'),
                                       (1.0, 'outside what the blend can reach'),
                                       (True, 'number'), ('2', 'number')])
def test_invalid_setpoints_are_refused_and_change_nothing(mi, match):
    line = Line(w0=GRADE_30)
    ctrl = auto_at(line)
    with pytest.raises(ValueError, match=match):
        ctrl.set_setpoint(mi)
    assert ctrl.setpoint == pytest.approx(M.mi(GRADE_30))
    assert run(ctrl, line, 4, 1)[0].status == 'ok' and ctrl.plan is None


def test_reach_follows_the_bounds():
    ctrl = QualityController(M, QualitySettings(blend_min=0.3, blend_max=0.7))
    lo, hi = ctrl.reach()
    assert lo == pytest.approx(M.mi(0.3)) and hi == pytest.approx(M.mi(0.7))
    with pytest.raises(ValueError, match=r'blend in \[0.3, 0.7\]'):
        ctrl.set_setpoint(4.0)


# -- live limits and feed -------------------------------------------------------------------
def test_bounds_tightened_live_make_the_command_return_at_the_rate_limit():
    line = Line(w0=GRADE_70)
    ctrl = auto_at(line)
    run(ctrl, line, 4, 1)
    ctrl.update_settings(dataclasses.replace(ctrl.settings, blend_max=0.6))
    moves = run(ctrl, line, 5, 5)
    assert [mv.status for mv in moves[:2]] == ['returning', 'returning']
    np.testing.assert_allclose([mv.command for mv in moves[:2]], [0.66, 0.62], atol=1e-6)
    assert all(mv.command <= 0.6 + 1e-12 for mv in moves[3:])


def test_integral_time_is_scheduled_with_the_feed():
    steps = {}
    for feed in (3.0, 6.0):
        ctrl = QualityController(M, setpoint_mi=2.0)
        ctrl.step(0.0, 1.83, True, 0.3, feed)
        ctrl.set_auto(True, 0.3)
        ctrl.step(TS, 1.83, True, 0.3, feed)             # first: the measured blend
        steps[feed] = ctrl.step(2 * TS, 1.83, True, 0.3, feed).command - 0.3
    assert steps[3.0] == pytest.approx(0.5 * steps[6.0], rel=1e-12)
    assert steps[6.0] == pytest.approx(tune_simc(M).kc * TS / 51.0 * math.log(2.0 / 1.83))


def test_reset_forgets_the_error_memory():
    ctrl = QualityController(M, setpoint_mi=2.0)
    ctrl.step(0.0, 1.83, True, 0.3, 6.0)
    ctrl.set_auto(True, 0.3)
    ctrl.step(TS, 1.83, True, 0.3, 6.0)
    ctrl.reset()
    a = ctrl.step(2 * TS, 1.6, True, 0.3, 6.0).command   # the error jumps: no P kick now
    assert a - 0.3 == pytest.approx(ctrl.tuning.kc * TS / 51.0 * math.log(2.0 / 1.6))


def test_blend_follow_settings_are_the_feeders():
    s = QualitySettings()
    assert s.follow == FollowSettings(0.05, 10.0, 2.0, 0.0, 0.0) and s.step == 0.04


def test_an_early_sample_after_a_late_one_moves_by_its_own_spacing_only():
    # a starved node: one sample 1.9 ts late, the next 0.1 ts after it; the feeders must
    # never see a move faster than rate_per_s, whatever the spacing of the samples
    s = QualitySettings()
    ctrl = QualityController(M, s, setpoint_mi=3.5)
    ctrl.step(0.0, 1.83, True, GRADE_30, 6.0)
    assert ctrl.set_auto(True, GRADE_30)[0]
    times = [1.0, 2.0, 3.0, 4.9, 5.0, 6.0, 6.05, 8.5, 8.6]
    sent = [(0.0, ctrl.step(0.5, 1.83, True, GRADE_30, 6.0).command)]
    t_prev = 0.5
    for t in (x * s.ts_s for x in times):
        mv = ctrl.step(t, 1.2, True, sent[-1][1], 6.0)       # MI far too low: full moves
        assert mv.send
        du = abs(mv.command - sent[-1][1])
        assert du <= s.rate_per_s * min(t - t_prev, s.ts_s) + 1e-12, (t, du)
        sent.append((t, mv.command))
        t_prev = t
    # the feedback wants 0.016 a sample: the early samples are the ones the limiter clips,
    # to exactly their spacing's worth; on-time samples move freely
    moves = np.diff([c for _, c in sent])
    spacing = np.diff([t for t, _ in sent])
    early = spacing < 0.5 * s.ts_s
    assert early.sum() == 3
    np.testing.assert_allclose(moves[early], s.rate_per_s * spacing[early])
    assert np.all(moves[~early][1:] > 2 * s.rate_per_s * 0.1 * s.ts_s)
