"""The lab-result layout shared by the simulator, the soft sensor and the tools."""
import math

import pytest

from tse_bringup.lab_result import LAB_RESULT_FIELDS, LAB_RESULT_LABEL, LabResult


def test_round_trip_through_the_message_data():
    r = LabResult(100.0, 150.0, 1.83, 1570.0)
    data = r.to_array()
    assert data == [100.0, 150.0, 1.83, 1570.0]
    assert LabResult.from_array(data) == r
    assert r.sample_mid_s == 125.0
    assert LAB_RESULT_LABEL.split(',') == list(LAB_RESULT_FIELDS)


def test_viscosity_may_be_missing():
    r = LabResult.from_array([0.0, 50.0, 3.2, math.nan])
    assert math.isnan(r.viscosity_pa_s)


@pytest.mark.parametrize('data, match', [
    ([0.0, 50.0, 3.2], 'expected 4'),
    ([0.0, 50.0, 3.2, 1.0, 2.0], 'expected 4'),
    ([50.0, 0.0, 3.2, 1000.0], 'window'),
    ([math.nan, 50.0, 3.2, 1000.0], 'window'),
    ([0.0, math.inf, 3.2, 1000.0], 'window'),
    ([0.0, 50.0, -1.0, 1000.0], 'melt_index_g_10min'),
    ([0.0, 50.0, 0.0, 1000.0], 'melt_index_g_10min'),
    ([0.0, 50.0, math.inf, 1000.0], 'melt_index_g_10min'),
    ([0.0, 50.0, 3.2, -5.0], 'viscosity_pa_s'),
])
def test_bad_results_are_refused_with_the_field_named(data, match):
    with pytest.raises(ValueError, match=match):
        LabResult.from_array(data)
