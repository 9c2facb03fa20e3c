"""MpcLoop: the closed_loop_mpc graph's loop around a 2x2 controller, at the plant rate."""
import math

import numpy as np
import pytest

from tse_mpc.control_move import Mode
from tse_mpc.limits import InputLimits
from tse_mpc.model_file import load_model_file
from tse_mpc.mpc_core import MpcController, MpcSettings
from tse_mpc.mpc_loop import MpcLoop
from tse_sim.plant import Commands, ExtruderPlant
from tse_sim.profile import load_profile


def _controller():
    return MpcController(load_model_file('thesis_ch6'),
                         MpcSettings(limits=InputLimits(max_rate=(5.0, 0.1))))


def _run(loop, plant, seconds, on_step=None):
    rows = []
    for _ in range(int(round(seconds / plant.dt_s))):
        cmd = loop.commands
        m = plant.step(Commands(float(cmd[0]), float(cmd[1])))
        if on_step is not None:
            on_step(m.time_s)
        mv = loop.sample(m.time_s, m.die_melt_temperature_c, m.die_melt_pressure_psi,
                         m.screw_speed_rpm, m.feed_rate_kg_h)
        rows.append((m.time_s, m.die_melt_temperature_c, m.die_melt_pressure_psi,
                     *loop.commands, mv is not None, loop.auto))
    return np.array(rows, dtype=float)


def test_samples_every_ts_engages_bumplessly_and_tracks_a_tm_step():
    plant = ExtruderPlant(load_profile('thesis_ch6'), seed=0, noise=False)
    plant.reset()
    held = plant.held_commands
    loop = MpcLoop(_controller(), [held.screw_speed_rpm, held.feed_rate_kg_h], ts_s=1.0,
                   enable_at_s=5.0)
    loop.set_setpoint(211.0, 350.0)

    def change(t):
        if abs(t - 60.0) < 1e-9:
            loop.set_setpoint(212.0, 350.0)

    a = _run(loop, plant, 900.0, change)
    t, tm, cmd_n, sampled, auto = a[:, 0], a[:, 1], a[:, 3], a[:, 5], a[:, 6]
    np.testing.assert_allclose(np.diff(t[sampled == 1.0]), 1.0)      # one sample a second
    t_on = t[sampled == 1.0][t[sampled == 1.0] >= 5.0][0]          # first sample from 5 s
    assert not auto[t < t_on - 1e-9].any() and auto[t >= t_on].all()
    # manual -> auto never moved the actuator: the first AUTO command is the held one
    first = int(np.flatnonzero(auto)[0])
    # (from the measured 140 rpm instead it would jump by the drive's 1 rpm offset)
    assert abs(cmd_n[first] - held.screw_speed_rpm) < 0.05
    assert np.abs(np.diff(cmd_n)).max() <= 5.0 + 1e-9                  # 5 rpm/s, 1 s samples
    assert abs(np.mean(tm[t > 800.0]) - 212.0) < 0.1


def test_start_from_measured_inputs_includes_the_drive_offset():
    plant = ExtruderPlant(load_profile('thesis_ch6'), seed=0, noise=False)
    plant.reset()
    loop = MpcLoop(_controller(), [139.0, 6.0], ts_s=1.0, enable_at_s=0.0,
                   start_from_commands=False)
    loop.set_setpoint(211.0, 350.0)
    a = _run(loop, plant, 3.0)
    assert a[-1, 6] == 1.0
    first = int(np.flatnonzero(a[:, 6])[0])
    assert a[first, 3] == pytest.approx(140.0, abs=0.2)   # measured N = command 139 + 1 rpm


def test_a_nan_pressure_is_held_by_the_filter_and_manual_sends_nothing():
    loop = MpcLoop(_controller(), [140.0, 6.0], ts_s=0.5, dt_s=0.1)
    for k in range(20):
        pm = math.nan if 5 <= k < 12 else 350.0
        loop.sample(0.1 * k, 211.0, pm, 141.0, 6.0)
    assert loop.controller.mode is Mode.MANUAL
    np.testing.assert_array_equal(loop.commands, [140.0, 6.0])
    assert loop.last_move is not None and not loop.last_move.send


@pytest.mark.parametrize('kwargs, match', [
    ({'ts_s': 0.25, 'dt_s': 0.1}, 'multiple'),
    ({'ts_s': 0.0}, 'must be finite'),
    ({'ts_s': 1.0, 'dt_s': math.nan}, 'must be finite'),
])
def test_bad_sampling_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MpcLoop(_controller(), [140.0, 6.0], **kwargs)


@pytest.mark.parametrize('commands', [[140.0], [math.nan, 6.0], [140.0, math.inf]])
def test_bad_start_commands_are_refused(commands):
    with pytest.raises(ValueError, match='commands'):
        MpcLoop(_controller(), commands, ts_s=1.0)
