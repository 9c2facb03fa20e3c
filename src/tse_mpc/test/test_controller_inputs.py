"""The set-point and measured-input checks the MPC and the PI baseline share."""
from __future__ import annotations

import numpy as np
import pytest

from tse_mpc.measurement_guard import GuardSettings, checked_setpoint, usable_measured_inputs
from tse_mpc.model_file import load_model_file

GUARD = GuardSettings()          # T_m 100..350 degC, P_m 0..5000 psi
INPUTS = load_model_file('thesis_ch6').inputs   # N through N^1.8, F identity


def test_setpoint_inside_the_band_is_returned_as_an_array():
    np.testing.assert_array_equal(checked_setpoint([212.0, 370.0], 2, GUARD), [212.0, 370.0])


@pytest.mark.parametrize('bad, why', [
    ([212.0], 'expected 2 values'),
    ([float('nan'), 350.0], 'plausibility band'),
    ([400.0, 350.0], 'plausibility band'),
    ([211.0, -1.0], 'plausibility band'),
])
def test_setpoint_rejections_name_the_reason(bad, why):
    with pytest.raises(ValueError, match=why):
        checked_setpoint(bad, 2, GUARD)


def test_measured_inputs():
    np.testing.assert_array_equal(usable_measured_inputs([140.0, 6.0], INPUTS), [140.0, 6.0])
    assert usable_measured_inputs(None, INPUTS) is None
    assert usable_measured_inputs([float('nan'), 6.0], INPUTS) is None
    assert usable_measured_inputs([0.0, 6.0], INPUTS) is None        # N^1.8 needs N > 0
    np.testing.assert_array_equal(usable_measured_inputs([140.0, 0.0], INPUTS), [140.0, 0.0])
    with pytest.raises(ValueError, match='expected 2 values'):
        usable_measured_inputs([140.0], INPUTS)
