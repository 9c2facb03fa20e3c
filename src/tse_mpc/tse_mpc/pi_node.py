"""ROS 2 node ``pi_controller``: decentralised PI baseline (T_m by N, P_m by F).

Same plumbing, topics, services, safety and shared parameters as the ``mpc`` node
(:class:`tse_mpc.mpc_node.ControllerNodeBase`); the status goes to ``pi/status``
(``std_msgs/String``). The gains are tuned at start (and on a live change of ``tau_c.*``)
from the same model file with the SIMC rules of :mod:`tse_mpc.pi_control` and logged.

Extra parameters
    ``tau_c.melt_temperature_s``, ``tau_c.melt_pressure_s`` (live, s): closed-loop time
    constants of the SIMC rule (0 = default ``max(theta, 2/3 tau)`` of the FOPDT fit).
"""
from __future__ import annotations

import sys
from typing import Any

from tse_bringup.base_node import ParamSpec
from tse_bringup.node_main import run_node
from tse_mpc.mpc_node import ControllerNodeBase
from tse_mpc.pi_control import PiController, PiSettings

__all__ = ['PiNode', 'main']


class PiNode(ControllerNodeBase):
    """The ``pi_controller`` node."""

    status_topic = 'pi/status'

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('pi_controller', [
            ParamSpec('tau_c.melt_temperature_s', 0.0, 'SIMC closed-loop time constant of the '
                      'T_m loop (0 = max(theta, 2/3 tau) of the fit)', 's', 0.0, 3600.0),
            ParamSpec('tau_c.melt_pressure_s', 0.0, 'SIMC closed-loop time constant of the '
                      'P_m loop (0 = max(theta, 2/3 tau) of the fit)', 's', 0.0, 3600.0),
        ], **kwargs)
        self._log_tuning()

    @staticmethod
    def settings_from(p: dict[str, Any]) -> PiSettings:
        """``PiSettings`` of the parameter set ``p`` (raises ValueError)."""
        tau_c = tuple(None if p[k] == 0.0 else p[k]
                      for k in ('tau_c.melt_temperature_s', 'tau_c.melt_pressure_s'))
        return PiSettings(ts=p['ts_s'], tau_c_s=tau_c, limits=ControllerNodeBase.limits_from(p),
                          guard=ControllerNodeBase.guard_from(p))

    def check_settings(self, p: dict[str, Any]) -> None:
        settings = self.settings_from(p)
        if getattr(self, 'spec', None) is not None:
            settings.limits.validate_for(self.spec, settings.ts)

    def make_controller(self, p: dict[str, Any]) -> PiController:
        return PiController(self.spec, self.settings_from(p))

    def apply_settings(self, p: dict[str, Any]) -> None:
        self.controller.update_settings(self.settings_from(p))
        self._log_tuning()

    def _log_tuning(self) -> None:
        for t in self.controller.tuning:
            f = t.fopdt
            self.get_logger().info(
                f'{t.output} by {t.input}: FOPDT K={f.gain:.4g} tau={f.tau_s:.1f} s '
                f'theta={f.theta_s:.1f} s; SIMC tau_c={t.tau_c_s:.1f} s -> Kc={t.kc:.4g} '
                f'({t.kc_engineering:.4g} per output unit in engineering units), '
                f'tau_I={t.tau_i_s:.1f} s')

    def extra_values(self) -> dict[str, Any]:
        values = {}
        for t in self.controller.tuning:
            values[f'kc.{t.output}'] = t.kc
            values[f'kc_engineering.{t.output}'] = t.kc_engineering
            values[f'tau_i_s.{t.output}'] = t.tau_i_s
        return values


def main(args=None) -> int:
    return run_node(PiNode, args)


if __name__ == '__main__':
    sys.exit(main())
