"""The station's per-controller whitelists against the parameters each node declares.

:mod:`tse_hmi.validation` types its tables (it imports no ROS); here each controller node is
built in process (private context, no spin) and its declared parameters are read through
rclpy's own ``list_parameters`` / ``describe_parameters``: the set-points and tuning names of
each kind must be exactly its writable numeric parameters, the boolean switches exactly its
writable booleans. A parameter added, renamed or made read-only on a node fails here until
the table follows. (A module of its own: it needs rclpy, which makes a test module serial.)
"""
from __future__ import annotations

import importlib

import pytest
from rcl_interfaces.msg import ParameterType

from tse_hmi.validation import KIND_BOOL_TUNING, KIND_MODULES, KIND_SETPOINTS, KIND_TUNING

NODE_CLASSES = {'mpc': 'MpcNode', 'pi': 'PiNode', 'npi': 'NpiNode', 'nmpc': 'NmpcNode',
                'quality': 'QualityControllerNode'}
#: rclpy's own parameters (the clock choice, the type-description service): never tuning
RCLPY_OWN = {'use_sim_time', 'start_type_description_service'}
NUMERIC = (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER)


def declared(ros_context, kind: str) -> dict[str, object]:
    """Name -> ``ParameterDescriptor`` of every parameter the node of ``kind`` declares."""
    cls = getattr(importlib.import_module(KIND_MODULES[kind]), NODE_CLASSES[kind])
    node = cls(context=ros_context)
    try:
        names = node.list_parameters([], 0).names
        return {n: d for n, d in zip(names, node.describe_parameters(names))
                if n not in RCLPY_OWN}
    finally:
        node.destroy_node()


def test_node_classes_cover_every_kind():
    assert set(NODE_CLASSES) == set(KIND_MODULES)


@pytest.mark.parametrize('kind', sorted(KIND_MODULES))
def test_whitelists_match_the_declared_parameters(ros_context, kind):
    params = declared(ros_context, kind)
    writable = {n: d for n, d in params.items() if not d.read_only}
    numeric = {n for n, d in writable.items() if d.type in NUMERIC}
    switches = {n for n, d in writable.items() if d.type == ParameterType.PARAMETER_BOOL}
    setpoints = {n for n in numeric if n.startswith('setpoint.')}
    tuning = set(KIND_TUNING[kind]) - set(KIND_BOOL_TUNING.get(kind, ()))
    assert set(KIND_SETPOINTS[kind]) == setpoints
    missing, extra = sorted(numeric - setpoints - tuning), sorted(tuning - numeric)
    assert not missing and not extra, (
        f'{kind}: writable numeric parameters not in KIND_TUNING: {missing}; in KIND_TUNING '
        f'but not a writable numeric parameter of {KIND_MODULES[kind]}: '
        f'{[(n, "read-only" if n in params else "not declared") for n in extra]}')
    assert set(KIND_BOOL_TUNING.get(kind, ())) == switches
    # the station sends a number as a double parameter: an integer one would be refused
    ints = sorted(n for n in numeric if writable[n].type == ParameterType.PARAMETER_INTEGER)
    assert not ints, f'{kind}: writable integer parameters {ints}: the station writes doubles'
