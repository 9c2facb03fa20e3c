"""Property tests: whatever arrives, MPC and PI commands stay inside bounds and rates."""
import copy
import functools

from hypothesis import given, HealthCheck, settings, strategies as st
import numpy as np

from tse_mpc.lti_model import discretise
from tse_mpc.model_file import load_model_file
from tse_mpc.mpc_core import MpcController, MpcSettings
from tse_mpc.pi_control import PiController

SPEC = load_model_file('thesis_ch6')
Y_NOM = SPEC.output_nominal()
LO, HI, RATE = np.array([110.0, 2.0]), np.array([170.0, 10.0]), np.array([5.0, 0.1])


@functools.lru_cache(maxsize=None)
def _model():
    return discretise(SPEC)


garbage = st.one_of(st.just(float('nan')), st.just(float('inf')), st.just(-float('inf')),
                    st.floats(-1e12, 1e12, allow_nan=False), st.just(0.0))
temperature = st.one_of(st.floats(195.0, 230.0), garbage)
pressure = st.one_of(st.floats(250.0, 500.0), garbage)
step = st.tuples(temperature, pressure,
                 st.one_of(st.none(), st.tuples(st.floats(200.0, 225.0), st.floats(300.0, 420.0))),
                 st.one_of(st.none(), st.tuples(garbage, garbage)),
                 st.sampled_from(['step', 'step', 'step', 'reset', 'manual', 'auto']))


def _exercise(ctrl, steps, u0):
    y0 = Y_NOM.copy()
    for k in range(3):
        ctrl.step(y0, float(k), u0)
    ok, why = ctrl.set_auto(True, u0)
    assert ok, why
    prev = u0.copy()
    for k, (t_m, p_m, sp, meas, action) in enumerate(steps, start=3):
        if sp is not None:
            ctrl.set_setpoint(sp)
        if action == 'reset':
            ctrl.reset()
        elif action == 'manual':
            ctrl.set_auto(False)
        elif action == 'auto':
            ctrl.set_auto(True, prev)
        mv = ctrl.step(np.array([t_m, p_m]), float(k), None if meas is None else
                       np.array(meas))
        # auto is re-entered with set_auto(True, prev), so prev stays the reference
        if mv.send:
            cmd = mv.commands
            assert np.all(np.isfinite(cmd))
            assert np.all(cmd >= LO - 1e-9) and np.all(cmd <= HI + 1e-9)
            assert np.all(np.abs(cmd - prev) <= RATE + 1e-9), (cmd, prev)
            prev = cmd


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(steps=st.lists(step, min_size=5, max_size=40), horizon=st.sampled_from([1, 3]),
       u0=st.tuples(st.floats(110.0, 170.0), st.floats(2.0, 10.0)))
def test_mpc_never_leaves_bounds_or_rates(steps, horizon, u0):
    ctrl = MpcController(_model(), MpcSettings(control_horizon=horizon))
    _exercise(ctrl, steps, np.array(u0))


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(steps=st.lists(step, min_size=5, max_size=40),
       u0=st.tuples(st.floats(110.0, 170.0), st.floats(2.0, 10.0)))
def test_pi_never_leaves_bounds_or_rates(steps, u0):
    _exercise(copy.deepcopy(_pi_prototype()), steps, np.array(u0))


@functools.lru_cache(maxsize=None)
def _pi_prototype():
    return PiController(SPEC)        # tuning (a least-squares fit) done once
