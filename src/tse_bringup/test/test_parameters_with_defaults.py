"""parameters_with_defaults: a node's parameter set built as the node would build it, and
the controllers' factories that use it refusing what their node refuses."""
from __future__ import annotations

import pytest

from tse_bringup.base_node import ParamSpec, parameters_with_defaults

SPECS = [ParamSpec('ts_s', 1.0, 'sample time', 's', 0.1, 10.0),
         ParamSpec('model_file', 'thesis_ch6', 'model'),
         ParamSpec('horizon', 70, 'samples', '', 1, 500)]


def test_defaults_then_overrides_an_integer_for_a_double_taken_as_typed():
    p = parameters_with_defaults({'ts_s': 2, 'use_sim_time': True}, SPECS, 'demo')
    assert p == {'ts_s': 2.0, 'model_file': 'thesis_ch6', 'horizon': 70}
    assert isinstance(p['ts_s'], float)


@pytest.mark.parametrize('overrides, needle', [
    ({'bogus': 1}, "unknown demo parameter(s) ['bogus']"),
    ({'ts_s': 50.0}, 'demo parameter ts_s: ts_s=50.0 is above its maximum 10.0'),
    ({'horizon': 2.5}, 'horizon must be of type int'),
    ({'ts_s': float('nan')}, 'ts_s must be finite'),
])
def test_unknown_names_and_refused_values_raise_naming_them(overrides, needle):
    with pytest.raises(ValueError) as err:
        parameters_with_defaults(overrides, SPECS, 'demo')
    assert needle in str(err.value)


def test_the_mpc_factory_refuses_a_value_the_mpc_node_refuses():
    from tse_mpc.mpc_node import mpc_from_parameters
    with pytest.raises(ValueError, match='prediction_horizon'):
        mpc_from_parameters({'prediction_horizon': 0})
    with pytest.raises(ValueError, match='unknown mpc parameter'):
        mpc_from_parameters({'horizon': 70})
