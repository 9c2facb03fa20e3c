"""The shipped ``thesis_ch6_coupled`` model's N -> P_m channel against the simulator.

g21 is the thesis's eq. 6.6 (P_m per unit u2 = N^-0.2) moved to the MPC's input u1 = N^1.8
by the chain rule at 140 rpm. An independent check: the deterministic ``thesis_ch6`` plant,
given a 2 rpm speed step at 140 rpm, must produce the pressure response the model predicts
from the speed the drive really turned.
"""
from __future__ import annotations

import control as ct
import numpy as np

from tse_mpc.model_file import load_model_file
from tse_sim.plant import Commands, ExtruderPlant
from tse_sim.profile import load_profile


def _channel(spec, output: str, input_: str):
    return next(c for c in spec.channels if c.output == output and c.input == input_)


def test_g21_matches_the_plants_speed_to_pressure_step():
    spec = load_model_file('thesis_ch6_coupled')
    g21 = _channel(spec, 'melt_pressure', 'screw_speed')
    assert g21.delay_s == 0.0
    profile = load_profile('thesis_ch6', overrides={'noise.enabled': False,
                                                    'drive.speed_offset_rpm': 0.0})
    plant = ExtruderPlant(profile, seed=0, dt_s=0.1)
    plant.reset()
    t_step, n0, n1 = 30.0, 140.0, 142.0
    pm, speed = [], []
    for k in range(int(330.0 / 0.1)):
        m = plant.step(Commands(n0 if k * 0.1 < t_step else n1, 6.0))
        pm.append(m.die_melt_pressure_psi)
        speed.append(m.screw_speed_rpm)
    pm, speed = np.asarray(pm), np.asarray(speed)
    # drive the model with the speed the plant's drive really turned (its 0.5 s lag)
    t = np.arange(pm.size) * 0.1
    u1_dev = speed ** 1.8 - n0 ** 1.8
    model_dev = ct.forced_response(ct.tf(list(g21.num), list(g21.den)), t, u1_dev).outputs
    plant_dev = pm - pm[int(t_step / 0.1) - 1]
    assert np.max(np.abs(model_dev)) > 2.0       # the transient this channel exists for
    # what is left is the N^-0.2 curvature over 2 rpm (the model is the tangent at 140 rpm)
    np.testing.assert_allclose(plant_dev, model_dev, atol=0.05)
    assert abs(ct.dcgain(ct.tf(list(g21.num), list(g21.den))) * 1.8 * 140.0 ** 0.8
               - (-0.476)) < 0.005      # psi per rpm at 140 rpm


def test_thesis_model_keeps_the_path_out():
    spec = load_model_file('thesis_ch6')
    assert not [c for c in spec.channels if c.output == 'melt_pressure'
                and c.input == 'screw_speed']
