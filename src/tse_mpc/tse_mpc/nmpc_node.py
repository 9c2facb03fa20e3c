"""ROS 2 node ``nmpc_controller``: the fuzzy multimodel MPC of thesis section 7.5.3 (T_m by N).

The plumbing (topics, ``~/enable``, stale-data hold, ramped command publication, bounds and
rate limits, diagnostics) is :class:`tse_mpc.multimodel_node.MultimodelControllerNode`; the
per-sample controller is :class:`tse_mpc.loop_controllers.NmpcLoopController` around
:class:`tse_mpc.nmpc_control.MultimodelMpc`.

Parameters (besides the common ones of :func:`tse_mpc.multimodel_node.common_specs`)
    All read-only. The defaults are the shipped n-MPC, chosen on the ch. 7 mismatch set
    (``docs/results/mismatch_ch7.md``): the nonlinear MPC on the global model eq. 7.3 with the
    Gauss-Newton planner, P 100 samples (400 s), 6 move blocks, move weight 0.15, input weight
    0.01, disturbance/noise ratio 0.2 (graph ``closed_loop_nmpc_global`` adds only its
    scheduling). The thesis's own n-MPC (fused, P 10, M 1, move weight 1, ratio 1) is
    ``tse_mpc/config/nmpc_node.thesis.params.yaml``, loaded by the graphs that reproduce
    ch. 7 (``closed_loop_nmpc``, ``_blended``, ``_tuned``, ``closed_loop_mpc130``).

    ``variant``: ``global`` (nonlinear MPC on eq. 7.3; ``control_horizon`` is then the number
    of move blocks), ``fused`` (the thesis: local MPC moves fused with the weights) or
    ``blended`` (one MPC on the blended local models); ``regimes`` (string array; empty =
    every regime of the model file, one name = a single linear MPC on that local model, e.g.
    ``[regime2]`` = the 130 rpm design, which then needs no scheduler); ``horizon``,
    ``control_horizon``; ``output_weight``, ``move_weight``, ``input_weight`` (MATLAB-style
    weights); ``disturbance_noise_ratio`` (Kalman tuning); ``membership_shape`` (the shape the
    ``global`` variant predicts the weights with along the horizon: set it to the scheduler's
    ``shape``); ``global_solver`` (``gauss_newton`` or ``trf``: the ``global`` variant's
    move-plan solver, see :mod:`tse_mpc.global_planner`).
"""
from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

from tse_bringup.base_node import ParamSpec, parameters_with_defaults
from tse_bringup.node_main import run_node
from tse_mpc.global_planner import SOLVERS
from tse_mpc.loop_controllers import NmpcLoopController
from tse_mpc.memberships import SHAPES
from tse_mpc.multimodel import MultimodelSpec, load_multimodel
from tse_mpc.multimodel_node import MultimodelControllerNode, common_specs, speed_limits
from tse_mpc.nmpc_control import VARIANTS, MultimodelMpc, NmpcSettings
from tse_mpc.npi_control import SpeedLimits
from tse_mpc.signal_check_params import MELT_TEMPERATURE

__all__ = ['NmpcNode', 'nmpc_specs', 'nmpc_spec_for', 'nmpc_from_parameters', 'nmpc_factory',
           'main']


def nmpc_specs() -> list[ParamSpec]:
    """The ``nmpc_controller`` node's own parameters (besides :func:`common_specs`).

    Defaults: the shipped n-MPC (module docstring). Why each value: P 100 x 4 s covers three
    local time constants, shorter plans first turn T_m the wrong way between the centres and
    may not move at all; move weight 0.15 (not 0.3 or 0.1): 0.3 missed the n-PI's IAE by 18 %
    on plant ``eq73_gain_x0.7``, 0.1 spent over a third of the n-PI's TV(N) on
    ``hammerstein_gain_x1.3``; Gauss-Newton plans as trf does at about half the compute
    (docs/multimodel.md).
    """
    return [
        ParamSpec('variant', 'global', 'global (nonlinear MPC on eq. 7.3), fused (local '
                  'moves fused, the thesis) or blended (one scheduled model)',
                  choices=VARIANTS, read_only=True),
        ParamSpec('regimes', [''], 'regimes to use (empty: all; one: a linear MPC)',
                  read_only=True),
        ParamSpec('horizon', 100, 'prediction horizon P', 'samples', 1, 1000,
                  read_only=True),
        ParamSpec('control_horizon', 6, 'control horizon M (global: number of move '
                  'blocks 1, 2, 4, ... samples)', 'samples', 1, 100, read_only=True),
        ParamSpec('output_weight', 1.0, 'weight on T_m (MATLAB-style, squared in the cost)',
                  '1/degC', 1e-6, 1e6, read_only=True),
        ParamSpec('move_weight', 0.15, 'weight on dN', '1/rpm', 0.0, 1e6, read_only=True),
        ParamSpec('input_weight', 0.01, 'weight on N - regime centre (global: towards the '
                  'target)', '1/rpm', 0.0, 1e6, read_only=True),
        ParamSpec('disturbance_noise_ratio', 0.2, 'output-disturbance / measurement noise '
                  'std of the Kalman design', '', 1e-6, 1e6, read_only=True),
        ParamSpec('membership_shape', 'triangular', 'membership shape the global variant '
                  "predicts the weights with (set it to the scheduler's shape)",
                  choices=SHAPES, read_only=True),
        ParamSpec('global_solver', 'gauss_newton', "solver of the global variant's move "
                  "plan: gauss_newton (a bounded Levenberg-Marquardt) or scipy's trf "
                  '(docs/control.md)', choices=SOLVERS, read_only=True),
    ]


def nmpc_spec_for(p: dict[str, Any], spec: MultimodelSpec) -> MultimodelSpec:
    """``spec`` reduced to the ``regimes`` parameter's regimes (all when it is empty)."""
    chosen = [r for r in p['regimes'] if r]
    if not chosen:
        return spec
    unknown = [r for r in chosen if r not in spec.names]
    if unknown:
        raise ValueError(f'regimes: {unknown} not in the model file regimes '
                         f'{list(spec.names)}')
    return MultimodelSpec(name=spec.name, regimes=tuple(r for r in spec.regimes
                                                        if r.name in chosen),
                          description=spec.description,
                          scheduling_variable=spec.scheduling_variable, ts_s=spec.ts_s)


def nmpc_from_parameters(p: dict[str, Any], spec: MultimodelSpec, limits: SpeedLimits
                         ) -> NmpcLoopController:
    """The controller the node runs, from its full parameter set ``p`` (defaults included)
    and the model file's ``spec`` (already reduced by :func:`nmpc_spec_for`)."""
    settings = NmpcSettings(
        variant=p['variant'], ts_s=p['ts_s'], horizon=p['horizon'],
        control_horizon=p['control_horizon'], output_weight=p['output_weight'],
        move_weight=p['move_weight'], input_weight=p['input_weight'], limits=limits,
        disturbance_noise_ratio=p['disturbance_noise_ratio'],
        plausible_range_c=(p['tm_plausible_min'], p['tm_plausible_max']),
        fault_timeout_s=p['fault_timeout_s'], membership_shape=p['membership_shape'],
        tm_checks=MELT_TEMPERATURE.checks(p), global_solver=p['global_solver'])
    return NmpcLoopController(MultimodelMpc(spec, settings))


def nmpc_factory(overrides: dict[str, Any]
                 ) -> tuple[Callable[[], NmpcLoopController], dict[str, Any]]:
    """A maker of fresh controllers as an ``nmpc`` node with ``overrides`` (a graph's or params
    file's values) builds them, and the node's full parameter set; raises ValueError on an
    unknown or refused parameter."""
    p = parameters_with_defaults(overrides, common_specs() + nmpc_specs(), 'nmpc')
    spec = nmpc_spec_for(p, load_multimodel(p['model_file']))
    limits = speed_limits(p)
    nmpc_from_parameters(p, spec, limits)                 # refuse a bad configuration now
    return (lambda: nmpc_from_parameters(p, spec, limits)), p


class NmpcNode(MultimodelControllerNode):
    """The ``nmpc_controller`` node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('nmpc_controller', nmpc_specs(), **kwargs)
        p = self.params
        slowest = max(m.time_constant_s for m in self.spec.models)
        if p['variant'] == 'global' and p['horizon'] * p['ts_s'] < 3.0 * slowest:
            self.get_logger().warn(
                f'horizon {p["horizon"]} x {p["ts_s"]} s is shorter than 3 local time constants '
                f'({3.0 * slowest:.0f} s): between the centres a move first turns T_m the '
                'wrong way, and a short plan may not move at all')
        self.get_logger().info(
            f'n-MPC {p["variant"]} over {list(self.spec.names)}, P {p["horizon"]}, '
            f'M {p["control_horizon"]}, t_s {p["ts_s"]} s')

    def make_controller(self, limits: SpeedLimits) -> NmpcLoopController:
        p = self.params
        self.spec = nmpc_spec_for(p, self.spec)
        if abs(p['ts_s'] - self.spec.ts_s) > 1e-9:
            self.get_logger().warn(f'ts_s {p["ts_s"]} s differs from the models\' '
                                   f'{self.spec.ts_s} s: the local models are re-sampled')
        self.controller = nmpc_from_parameters(p, self.spec, limits)
        return self.controller

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        super().on_parameters_changed(changed)
        p = self.params
        if ({'tm_plausible_min', 'tm_plausible_max', 'fault_timeout_s'}
                | MELT_TEMPERATURE.keys()) & set(changed):
            self.controller.set_guard((p['tm_plausible_min'], p['tm_plausible_max']),
                                      p['fault_timeout_s'], self.tm_checks())


def main(args: list[str] | None = None) -> int:
    """Entry point ``nmpc_node``."""
    return run_node(NmpcNode, args)


if __name__ == '__main__':
    sys.exit(main())
