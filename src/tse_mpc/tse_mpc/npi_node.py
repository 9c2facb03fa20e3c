"""ROS 2 node ``npi_controller``: the fuzzy n-PI of thesis section 7.5.1 (T_m by N).

The plumbing (topics, ``~/enable``, ``~/reset``, stale-data hold, ramped command publication,
bounds and rate limits, actuator supervision, diagnostics) is
:class:`tse_mpc.multimodel_node.MultimodelControllerNode`, whose module docstring lists the
topics, services, safety and common parameters; the per-sample controller is
:class:`tse_mpc.loop_controllers.NpiLoopController` around
:class:`tse_mpc.npi_control.NonlinearPi`.

Parameters (n-PI)
    ``model_file`` (read-only, ``thesis_ch7``: the local tunings of Table 7.3), ``ts_s``
    (read-only, 4 s), ``setpoint_weight`` (live, b of the proportional term), besides the
    common ones of :func:`tse_mpc.multimodel_node.common_specs`.
"""
from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

from tse_bringup.base_node import ParamSpec, parameters_with_defaults
from tse_bringup.node_main import run_node
from tse_mpc.loop_controllers import NpiLoopController, melt_temperature_guard
from tse_mpc.measurement_guard import MeasurementGuard
from tse_mpc.multimodel import MultimodelSpec, load_multimodel
from tse_mpc.multimodel_node import MultimodelControllerNode, common_specs, speed_limits
from tse_mpc.npi_control import NonlinearPi, NpiSettings, SpeedLimits
from tse_mpc.signal_check_params import MELT_TEMPERATURE

__all__ = ['NpiNode', 'npi_specs', 'npi_guard', 'npi_from_parameters', 'npi_factory', 'main']


def npi_specs() -> list[ParamSpec]:
    """The ``npi_controller`` node's own parameters (besides :func:`common_specs`)."""
    return [ParamSpec('setpoint_weight', 1.0, 'b of the proportional error b r - y (1: thesis, '
                      '0: no set-point kick)', '', 0.0, 1.0)]


def npi_guard(p: dict[str, Any]) -> MeasurementGuard:
    """The T_m guard of the n-PI from its parameters."""
    return melt_temperature_guard((p['tm_plausible_min'], p['tm_plausible_max']),
                                  p['fault_timeout_s'], MELT_TEMPERATURE.checks(p))


def npi_from_parameters(p: dict[str, Any], spec: MultimodelSpec, limits: SpeedLimits
                        ) -> NpiLoopController:
    """The controller the node runs, from its full parameter set ``p`` (defaults included)
    and the model file's ``spec``."""
    return NpiLoopController(
        NonlinearPi(NpiSettings.from_spec(spec, ts_s=p['ts_s'], limits=limits,
                                          setpoint_weight=p['setpoint_weight'])),
        spec.names, npi_guard(p))


def npi_factory(overrides: dict[str, Any]
                ) -> tuple[Callable[[], NpiLoopController], dict[str, Any]]:
    """A maker of fresh controllers as an ``npi`` node with ``overrides`` builds them, and the
    node's full parameter set; raises ValueError on an unknown or refused parameter."""
    p = parameters_with_defaults(overrides, common_specs() + npi_specs(), 'npi')
    spec, limits = load_multimodel(p['model_file']), speed_limits(p)
    npi_from_parameters(p, spec, limits)                  # refuse a bad configuration now
    return (lambda: npi_from_parameters(p, spec, limits)), p


class NpiNode(MultimodelControllerNode):
    """The ``npi_controller`` node."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('npi_controller', npi_specs(), **kwargs)
        self.get_logger().info(
            f'n-PI over {list(self.spec.names)} (K_c '
            f'{self.controller.pi.settings.kc.round(2).tolist()} rpm/degC), '
            f't_s {self.params["ts_s"]} s')

    def make_controller(self, limits: SpeedLimits) -> NpiLoopController:
        self.controller = npi_from_parameters(self.params, self.spec, limits)
        return self.controller

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        super().on_parameters_changed(changed)
        if 'setpoint_weight' in changed:
            self.controller.set_setpoint_weight(self.params['setpoint_weight'])
        if ({'tm_plausible_min', 'tm_plausible_max', 'fault_timeout_s'}
                | MELT_TEMPERATURE.keys()) & set(changed):
            self.controller.set_guard(npi_guard(self.params))


def main(args: list[str] | None = None) -> int:
    """Entry point ``npi_node``."""
    return run_node(NpiNode, args)


if __name__ == '__main__':
    sys.exit(main())
