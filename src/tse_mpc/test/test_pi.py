"""PI baseline: FOPDT fit, SIMC gains from the model, anti-windup, bumpless, fault hold."""
import numpy as np
import pytest

from tse_mpc.control_move import Level, Mode
from tse_mpc.limits import InputLimits
from tse_mpc.lti_model import discretise
from tse_mpc.measurement_guard import GuardSettings
from tse_mpc.model_file import ChannelSpec, InputSpec, ModelSpec, OutputSpec, load_model_file
from tse_mpc.pi_control import fit_fopdt, PiController, PiLoop, PiSettings, tune_pi

SPEC = load_model_file('thesis_ch6')
Y_NOM, U_NOM = SPEC.output_nominal(), SPEC.input_nominal()
RATE = np.array([5.0, 0.1])


@pytest.fixture(scope='module')
def model():
    return discretise(SPEC)


@pytest.fixture(scope='module')
def tuning():
    return tune_pi(SPEC, PiSettings().pairing, 1.0)


class Plant:
    def __init__(self, model, u=U_NOM):
        self.m, self.x, self.d = model, model.steady_state(SPEC.inputs_to_model(u)), 0.0

    def y(self):
        return self.m.C @ self.x + Y_NOM + self.d

    def apply(self, u):
        self.x = self.m.A @ self.x + self.m.B @ SPEC.inputs_to_model(u)


def start(ctrl, plant, u=U_NOM):
    for k in range(3):
        ctrl.step(plant.y(), k, u)
        plant.apply(u)
    assert ctrl.set_auto(True, u) == (True, '')
    return 3


def run(ctrl, plant, t, n):
    out = []
    prev = ctrl._prev_cmd.copy()
    for k in range(n):
        mv = ctrl.step(plant.y(), t + k)
        assert np.all(np.abs(mv.commands - prev) <= RATE + 1e-9)
        assert np.all(mv.commands >= [110.0, 2.0]) and np.all(mv.commands <= [170.0, 10.0])
        prev = mv.commands
        plant.apply(mv.commands)
        out.append(mv)
    return out


def test_fopdt_fit_recovers_an_exact_fopdt_model():
    ch = ChannelSpec('y', 'u', 'continuous', (2.0,), (7.0, 1.0), delay_s=5.0)
    spec = ModelSpec('fopdt', 1.0, (InputSpec('u', '-', 1.0),), (OutputSpec('y', '-', 0.0),),
                     (ch,))
    fit = fit_fopdt(discretise(spec), 0, 0)
    assert fit.gain == pytest.approx(2.0, rel=1e-9)
    assert fit.tau_s == pytest.approx(7.0, rel=1e-4)
    assert fit.theta_s == pytest.approx(5.0, abs=1e-3)
    assert fit.rms_error < 1e-5


def test_thesis_tuning_follows_simc_from_the_model_fit(model, tuning):
    t_loop, p_loop = tuning
    assert (t_loop.output, t_loop.input) == ('melt_temperature', 'screw_speed')
    assert (p_loop.output, p_loop.input) == ('melt_pressure', 'feed_rate')
    np.testing.assert_allclose([t_loop.fopdt.gain, p_loop.fopdt.gain],
                               [model.dc_gain()[0, 0], model.dc_gain()[1, 1]], rtol=1e-12)
    for t in tuning:
        f = t.fopdt
        assert f.rms_error < 0.03                        # FOPDT describes the channel well
        assert t.tau_c_s == pytest.approx(max(f.theta_s, 2.0 * f.tau_s / 3.0, 1.0))
        assert t.kc == pytest.approx(f.tau_s / (f.gain * (t.tau_c_s + f.theta_s)), rel=1e-12)
        assert t.tau_i_s == pytest.approx(min(f.tau_s, 4 * (t.tau_c_s + f.theta_s)))
        assert t.kc > 0                                   # both gains are positive
    # P_m/F: the 24 s dead time + ZOH sample + inverse response make theta > 25 s
    assert 25.0 < p_loop.fopdt.theta_s < 32.0
    # T_m/N: tau near the dominant pole 1/0.0245 = 40.7 s (plus half the fast one)
    assert 38.0 < t_loop.fopdt.tau_s < 48.0
    # engineering gain at 140 rpm: kc / (1.8 * 140^0.8) rpm per degC
    assert t_loop.kc_engineering == pytest.approx(t_loop.kc / (1.8 * 140.0 ** 0.8), rel=1e-12)


def test_closed_loop_is_offset_free_on_setpoint_steps(model):
    ctrl = PiController(SPEC)
    plant = Plant(model)
    t = start(ctrl, plant)
    ctrl.set_setpoint([212.0, 370.0])
    t += len(run(ctrl, plant, t, 1500))
    np.testing.assert_allclose(plant.y(), [212.0, 370.0], atol=1e-3)
    plant.d = np.array([-0.5, 10.0])
    run(ctrl, plant, t, 1500)
    np.testing.assert_allclose(plant.y(), [212.0, 370.0], atol=1e-3)


def test_no_windup_when_saturated(model):
    """An unreachable T_m set-point drives N to 170 rpm for 10 min; when the set-point comes
    back the speed leaves the bound at once (velocity form: nothing to unwind)."""
    ctrl = PiController(SPEC)
    plant = Plant(model)
    t = start(ctrl, plant)
    ctrl.set_setpoint([240.0, 350.0])
    moves = run(ctrl, plant, t, 600)
    t += 600
    assert moves[-1].commands[0] == 170.0 and moves[-100].commands[0] == 170.0
    ctrl.set_setpoint([211.0, 350.0])
    after = run(ctrl, plant, t, 3)
    assert after[0].commands[0] < 170.0
    assert after[0].commands[0] == pytest.approx(165.0)          # full rate down at once


def test_bumpless_transfer(model, tuning):
    u_manual = np.array([150.0, 7.0])
    plant = Plant(model, u_manual)
    ctrl = PiController(SPEC)
    for k in range(3):
        mv = ctrl.step(plant.y(), k, u_manual)
        assert mv.mode is Mode.MANUAL and not mv.send
    ctrl.set_setpoint(plant.y())
    assert ctrl.set_auto(True) == (True, '')
    first = ctrl.step(plant.y(), 3)
    np.testing.assert_allclose(first.commands, u_manual, atol=1e-9)
    # with an error present, the first move is the integral term only (no proportional kick)
    ctrl2 = PiController(SPEC)
    plant = Plant(model, u_manual)
    ctrl2.set_setpoint(plant.y() + [0.0, 0.5])
    for k in range(3):
        ctrl2.step(plant.y(), k, u_manual)
    ctrl2.set_auto(True)
    first = ctrl2.step(plant.y(), 3)
    p_loop = tuning[1]
    assert first.commands[1] - 7.0 == pytest.approx(p_loop.kc * 1.0 / p_loop.tau_i_s * 0.5,
                                                    rel=1e-9)
    assert first.commands[0] == pytest.approx(150.0, abs=1e-9)


def test_fault_holds_and_resumes(model):
    ctrl = PiController(SPEC, PiSettings(guard=GuardSettings(fault_timeout_s=3.0)))
    plant = Plant(model)
    t = start(ctrl, plant)
    ctrl.set_setpoint([211.5, 360.0])
    t += len(run(ctrl, plant, t, 20))
    prev = ctrl._prev_cmd.copy()
    levels = []
    for k in range(6):
        y = plant.y()
        y[0] = np.nan
        mv = ctrl.step(y, t + k)
        levels.append(mv.level)
        # the T_m loop holds its input while T_m is invalid
        assert mv.commands[0] == prev[0]
        assert abs(mv.commands[1] - prev[1]) <= 0.1 + 1e-9
        prev = mv.commands
        plant.apply(mv.commands)
    assert levels == [Level.WARN] * 4 + [Level.ERROR] * 2
    mv = ctrl.step(plant.y(), t + 6)
    assert mv.level is Level.OK and np.all(np.abs(mv.commands - prev) <= RATE + 1e-9)


def test_explicit_loops_override_the_tuning():
    loops = (PiLoop('melt_temperature', 'screw_speed', 1000.0, 40.0),
             PiLoop('melt_pressure', 'feed_rate', 0.002, 15.0))
    ctrl = PiController(SPEC, PiSettings(loops=loops))
    assert ctrl.loops == loops
    with pytest.raises(ValueError, match='loops: must follow the pairing order'):
        PiSettings(loops=loops[::-1])


@pytest.mark.parametrize('kwargs, match', [
    (dict(ts=0.0), 'ts: must be a positive number'),
    (dict(pairing=()), 'pairing: at least one loop'),
    (dict(pairing=(('melt_temperature', 'screw_speed'), ('melt_temperature', 'feed_rate'))),
     'pairing: each output and input at most once'),
    (dict(tau_c_s=(None,)), 'tau_c_s: one entry per loop'),
])
def test_settings_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PiSettings(**kwargs)


def test_pi_loop_validation():
    with pytest.raises(ValueError, match='kc: must be finite and non-zero'):
        PiLoop('a', 'b', 0.0, 1.0)
    with pytest.raises(ValueError, match='tau_i_s: must be > 0'):
        PiLoop('a', 'b', 1.0, -1.0)


def test_start_from_the_actuator_setpoint_not_the_measured_input(model):
    """Issue 13: the drive turns 1 rpm above the 142 rpm it holds; AUTO starts from 142."""
    plant = Plant(model, np.array([143.0, 6.0]))
    ctrl = PiController(SPEC)
    for k in range(3):
        ctrl.step(plant.y(), k, [143.0, 6.0])
    ctrl.set_setpoint(plant.y())
    assert ctrl.set_auto(True, [143.0, 6.0], start_from=[142.0, 6.0]) == (True, '')
    first = ctrl.step(plant.y(), 3)
    np.testing.assert_allclose(first.commands, [142.0, 6.0], atol=1e-9)
    ok, why = PiController(SPEC).set_auto(True, [143.0, 6.0], start_from=[300.0, 6.0])
    assert not ok


def test_tightened_bounds_are_accepted_and_the_command_returns_at_the_rate_limit(model):
    plant = Plant(model)
    ctrl = PiController(SPEC)
    t = start(ctrl, plant)
    ctrl.set_setpoint(Y_NOM + [1.0, 0.0])     # pulls N up against the new bound
    t += len(run(ctrl, plant, t, 30))
    prev = ctrl.last_command
    assert prev[0] > 145.0
    narrow = PiSettings(limits=InputLimits((110.0, 2.0), (130.0, 10.0), (5.0, 0.1)))
    ctrl.update_settings(narrow)
    assert ctrl.mode is Mode.AUTO
    codes = []
    for k in range(12):
        mv = ctrl.step(plant.y(), t + k)
        assert np.all(np.abs(mv.commands - prev) <= RATE + 1e-9)
        plant.apply(mv.commands)
        prev = mv.commands
        codes.append(mv.status)
    assert codes[0] == 'returning' and codes[-1] != 'returning', codes
    assert prev[0] <= 130.0 + 1e-9


def test_steps_closer_than_ts_move_by_the_time_that_passed(model):
    """Two samples 0.1 s apart (a timer catching up on sim time): the second command is
    within rate x 0.1 s of the first; at the normal spacing the move is worth the whole sample."""
    plant = Plant(model)
    ctrl = PiController(SPEC)
    t = start(ctrl, plant)
    ctrl.set_setpoint(Y_NOM + [8.0, 80.0])
    first = ctrl.step(plant.y(), t)
    second = ctrl.step(plant.y(), t + 0.1)
    assert np.all(np.abs(second.commands - first.commands) <= RATE * 0.1 + 1e-9)
    third = ctrl.step(plant.y(), t + 1.1)
    assert np.all(np.abs(third.commands - second.commands) <= RATE + 1e-9)
    assert np.any(np.abs(third.commands - second.commands) > RATE * 0.1 * 2)
