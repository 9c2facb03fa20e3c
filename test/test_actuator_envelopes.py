"""Every shipped controller's command limits lie inside the field bridges' guards (no ROS).

The PLC and feeder bridges clamp and rate-limit every command (``command_guard``): their last
line of defence must be looser than what any shipped controller may command, or a
controller near its bound is silently clamped on a real line while it believes its own
command went through. Checked for the controller nodes' defaults and for every controller
of every shipped graph as its params files and inline values give it.
"""
from __future__ import annotations

import pytest

from tse_bringup.base_node import ParamSpec
from tse_bringup.graph_description import GraphDescription, shipped_graphs
from tse_drivers.registers import load_register_map
from tse_drivers.tag_table import load_tag_table
from tse_mpc import mpc_node, multimodel_node

SPEED_KEYS = ('screw_speed.min_rpm', 'screw_speed.max_rpm', 'screw_speed.rate_rpm_s')
FEED_KEYS = ('feed_rate.min_kg_h', 'feed_rate.max_kg_h', 'feed_rate.rate_kg_h_s')

#: The limit parameters of each controller node module (the 2x2 nodes command N and F, the
#: multimodel nodes N only).
SPECS: dict[str, list[ParamSpec]] = {
    'tse_mpc.mpc_node': mpc_node.common_specs(),
    'tse_mpc.pi_node': mpc_node.common_specs(),
    'tse_mpc.npi_node': multimodel_node.common_specs(),
    'tse_mpc.nmpc_node': multimodel_node.common_specs(),
}


def _limits(module: str, overrides: dict) -> dict[str, float]:
    p = {s.name: s.default for s in SPECS[module] if s.name in SPEED_KEYS + FEED_KEYS}
    p.update({k: float(v) for k, v in overrides.items() if k in p})
    return p


def _cases() -> list[tuple[str, str, dict[str, float]]]:
    cases = [(f'{m} defaults', m, _limits(m, {})) for m in SPECS]
    for name in shipped_graphs():
        for node in GraphDescription.load(name).nodes:
            if node.module in SPECS:
                cases.append((f'{name}/{node.name}', node.module,
                              _limits(node.module, node.effective_parameters())))
    return cases


def _guard(table, topic: str):
    return next(c.guard for c in table.commands if c.topic == topic)


CASES = _cases()


@pytest.mark.parametrize('where, module, limits', CASES, ids=[c[0] for c in CASES])
def test_controller_limits_lie_inside_the_bridge_guards(where, module, limits):
    speed = _guard(load_tag_table(), 'drive/screw_speed/command')
    assert speed.low <= limits['screw_speed.min_rpm'], (where, speed)
    assert limits['screw_speed.max_rpm'] <= speed.high, (where, speed)
    assert limits['screw_speed.rate_rpm_s'] <= speed.rate_limit_per_s, (where, speed)
    if 'feed_rate.min_kg_h' in limits:
        feed = load_register_map().command.guard
        assert feed.low <= limits['feed_rate.min_kg_h'], (where, feed)
        assert limits['feed_rate.max_kg_h'] <= feed.high, (where, feed)
        assert limits['feed_rate.rate_kg_h_s'] <= feed.rate_limit_per_s, (where, feed)


def test_the_cases_cover_both_controller_families_in_graphs():
    wheres = [w for w, _, _ in CASES]
    assert any('closed_loop_mpc/' in w for w in wheres)
    assert any('nmpc' in w and '/' in w for w in wheres)
    assert any(m == 'tse_mpc.npi_node' for _, m, _ in CASES)
