"""ROS 2 node ``ewma_filter``: EWMA filter of thesis eq. 4.10-4.12 on a set of channels.

Topics (relative; namespace ``/tse``)
    Subscribed: each name in ``channels`` (``std_msgs/Float64``).
    Published: ``<channel>/filtered`` (``std_msgs/Float64``), once per accepted input sample.

Behaviour
    Each channel initialises on its first accepted sample (output = input). A NaN/inf sample
    is rejected: the state is untouched, nothing is published (the last published value
    stands, and a consumer's own staleness check sees that no new data came), and the
    rejection is reported in the diagnostics. A channel with no accepted sample for
    ``stale_timeout_s`` (ROS time) is reported stale (WARN).

Services
    ``~/reset`` (``std_srvs/Trigger``): every channel re-initialises on its next sample.

Parameters
    ``channels`` (read-only, default ``['die/melt_pressure']``: thesis ch. 4 filters P_m and
    leaves T_m unfiltered), ``alpha`` (live, one per channel, in (0, 1]; thesis 0.03 at
    10 Hz), ``tau_f_s`` (live, one per channel; > 0 overrides alpha with
    ``alpha = t_s / (tau_f + t_s)``, eq. 4.11; all zero: alpha rules), ``sample_time_s``
    (live, 0.1 s),
    ``stale_timeout_s`` (live).
"""
from __future__ import annotations

import math
import sys
from typing import Any

from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode
from tse_bringup.node_main import run_node
from tse_bringup.qos import MEASUREMENT_PUB_QOS, STREAM_SUB_QOS
from tse_mpc.ewma import alpha_from_time_constant, EwmaFilter, THESIS_ALPHA

__all__ = ['EwmaFilterNode', 'main', 'effective_alphas']


def effective_alphas(p: dict[str, Any]) -> list[float]:
    """Alpha per channel from the ``alpha``/``tau_f_s`` parameters (raises ValueError)."""
    channels, alphas, taus = list(p['channels']), list(p['alpha']), list(p['tau_f_s'])
    if len(alphas) != len(channels):
        raise ValueError(f'alpha: {len(alphas)} values for {len(channels)} channels')
    if all(t == 0.0 for t in taus):
        taus = []                    # the default [0.0]: alpha rules for every channel
    if taus and len(taus) != len(channels):
        raise ValueError(f'tau_f_s: {len(taus)} values for {len(channels)} channels '
                         '(or all zero)')
    out = []
    for i, name in enumerate(channels):
        tau = float(taus[i]) if taus else 0.0
        if not math.isfinite(tau) or tau < 0.0:
            raise ValueError(f'tau_f_s[{i}] ({name}): must be >= 0, got {tau}')
        a = alpha_from_time_constant(tau, p['sample_time_s']) if tau > 0 else float(alphas[i])
        if not (math.isfinite(a) and 0.0 < a <= 1.0):
            raise ValueError(f'alpha[{i}] ({name}): must be in (0, 1], got {a}')
        out.append(a)
    return out


def _channels_reason(value: Any) -> str | None:
    names = list(value)
    if not names or any(not isinstance(n, str) or not n.strip() for n in names):
        return 'channels: a non-empty list of topic names is needed'
    if len(set(names)) != len(names):
        return f'channels: duplicate topic in {names}'
    return None


class EwmaFilterNode(TseNode):
    """The ``ewma_filter`` node (one :class:`~tse_mpc.ewma.EwmaFilter` per channel)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('ewma_filter', param_specs=[
            ParamSpec('channels', ['die/melt_pressure'], 'input topics; output on '
                      '<input>/filtered', read_only=True, validator=_channels_reason),
            ParamSpec('alpha', [THESIS_ALPHA['die/melt_pressure']], 'smoothing factor per '
                      'channel, (0, 1]; 1 = unfiltered (eq. 4.10)'),
            ParamSpec('tau_f_s', [0.0], 'filter time constant per channel; > 0 overrides '
                      'alpha with t_s/(tau_f + t_s) (eq. 4.11); all zero = use alpha', 's'),
            ParamSpec('sample_time_s', 0.1, 'input sample time for the tau_f rule', 's', 1e-4,
                      60.0),
            ParamSpec('stale_timeout_s', 1.0, 'no accepted sample for this long = stale', 's',
                      0.01, 3600.0),
        ], **kwargs)
        reason = self.validate_parameters(self.params)
        if reason:
            raise ValueError(reason)
        alphas = effective_alphas(self.params)
        self.channels = list(self.params['channels'])
        self.filters = {name: EwmaFilter(a) for name, a in zip(self.channels, alphas)}
        self.last_reason = {name: '' for name in self.channels}
        self._pubs = {name: self.create_publisher(Float64, f'{name}/filtered',
                                                      MEASUREMENT_PUB_QOS)
                      for name in self.channels}
        for name in self.channels:
            self.create_subscription(Float64, name, lambda msg, n=name: self._on_raw(n, msg),
                                     STREAM_SUB_QOS)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.get_logger().info('filtering ' + ', '.join(
            f'{n} (alpha {a:.4g})' for n, a in zip(self.channels, alphas)))

    def now_s(self) -> float:
        """ROS time (sim time under ``use_sim_time``), s."""
        return self.get_clock().now().nanoseconds * 1e-9

    def validate_parameters(self, proposed: dict[str, Any]) -> str | None:
        try:
            effective_alphas(proposed)
        except ValueError as exc:
            return str(exc)
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if {'alpha', 'tau_f_s', 'sample_time_s'} & set(changed):
            for name, a in zip(self.channels, effective_alphas(self.params)):
                self.filters[name].set_alpha(a)
            self.get_logger().info('alpha now ' + ', '.join(
                f'{n} {f.alpha:.4g}' for n, f in self.filters.items()))

    def _on_raw(self, name: str, msg: Float64) -> None:
        sample = self.filters[name].step(msg.data, self.now_s())
        if not sample.accepted:
            self.last_reason[name] = sample.reason
            self.log_once(f'rejected:{name}', f'{name}: {sample.reason}')
            return
        self.end_episode(f'rejected:{name}', f'{name}: valid samples again')
        self._pubs[name].publish(Float64(data=float(sample.value)))

    def _on_reset(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        for f in self.filters.values():
            f.reset()
        res.success, res.message = True, 'all channels re-initialise on their next sample'
        self.get_logger().info(res.message)
        return res

    def diagnostics(self):
        now = self.now_s()
        timeout = self.params['stale_timeout_s']
        out = []
        for name, f in self.filters.items():
            stale = f.is_stale(now, timeout)
            values = {'alpha': f.alpha, 'value': f.value, 'accepted': f.accepted,
                      'rejected': f.rejected, 'stale': stale}
            if self.last_reason[name]:
                values['last_rejection'] = self.last_reason[name]
            if stale:
                level, text = DiagLevel.WARN, f'stale: no valid sample for > {timeout:g} s'
            elif self.episode_active(f'rejected:{name}'):
                level, text = DiagLevel.WARN, f'holding: {self.last_reason[name]}'
            else:
                level, text = DiagLevel.OK, 'filtering'
            out.append(self.make_status(level, text, values, component=name))
        return out


def main(args=None) -> int:
    return run_node(EwmaFilterNode, args)


if __name__ == '__main__':
    sys.exit(main())
