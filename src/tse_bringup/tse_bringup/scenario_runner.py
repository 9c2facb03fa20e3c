"""Run a scenario on the full node graph: every node its own process, accelerated sim time.

Sequence: start the graph with the simulator paused, wait until every node is discoverable,
every sim topic has delivered and the recorder subscribes to it, and every node reports each
of its publishers and subscriptions matched to all the peers the runner sees
(:mod:`tse_bringup.graph_links`: a controller whose subscription matched the simulator's
publisher late missed the run's first seconds and refused the scenario's enable), un-pause
the simulator, play the timed actions in sim time (showing progress), stop the graph (the
recorder closes its bag), then call the scenario's report function on the bag and write
``metrics.json``.

The run then checks itself (:mod:`tse_bringup.run_validity`): controller steps against sim
time, every measurement in time, recorded against published counts, the recorder's end against
the run's and the simulator's, stamps in order. ``metrics.json`` carries ``run_checks`` and
``valid``; a run that fails a check is invalid and is never reported as a result.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tse_bringup.graph_description import GraphDescription
from tse_bringup.launcher import GraphLauncher
from tse_bringup.scenario import Action, Scenario

__all__ = ['ScenarioRun', 'run_scenario', 'run_summary', 'SIM_NODE', 'RECORDER_NODE', 'SIM_TOPICS']

SIM_NODE = 'extruder_sim'
RECORDER_NODE = 'recorder'
SIM_TOPICS = ('die/melt_temperature', 'die/melt_pressure', 'drive/screw_speed',
              'feeder/feed_rate')


@dataclass
class ScenarioRun:
    """What a finished run left behind, handed to the report function."""

    scenario: Scenario
    run_dir: Path
    bag_path: Path
    seed: int
    namespace: str
    wall_time_s: float = 0.0
    sim_time_s: float = 0.0
    actions_done: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)
    figures: list[Path] = field(default_factory=list)
    sim_start_s: float | None = None     # absolute sim time of the run's start and end
    sim_end_s: float | None = None
    controller_period_s: float | None = None     # the controller's ts_s, asked while it ran
    run_checks: dict[str, Any] = field(default_factory=dict)
    valid: bool = True
    links_wait_s: float | None = None     # wall time waited for the graph's links to match

    @property
    def failed_checks(self) -> list[dict[str, Any]]:
        """The run checks that failed (empty for a valid run)."""
        return [c for c in self.run_checks.values() if c.get('passed') is False]

    def topic(self, relative: str) -> str:
        """Absolute topic name in the run's namespace."""
        return relative if relative.startswith('/') else f"{self.namespace.rstrip('/')}/{relative}"


class _Operator:
    """The runner's own node: sim clock, services, parameters and publications."""

    def __init__(self, domain_id: int, namespace: str) -> None:
        from tse_bringup.testing.ros_processes import TestNode
        self.client = TestNode(domain_id, name='scenario_operator', use_sim_time=True)
        self.ns = namespace.rstrip('/')
        self._pubs: dict[str, Any] = {}
        self.links: dict[str, Any] = {}
        from diagnostic_msgs.msg import DiagnosticArray
        self.client.node.create_subscription(DiagnosticArray, '/diagnostics',
                                             self._on_diagnostics, 100)

    def _on_diagnostics(self, msg: Any) -> None:
        from tse_bringup.graph_links import links_of_status
        for st in msg.status:
            found = links_of_status(st.name, {kv.key: kv.value for kv in st.values})
            if found is not None:
                self.links[found[0]] = found[1]

    def unmatched_links(self, nodes: tuple[str, ...]) -> list[str]:
        """The endpoints of ``nodes`` (fully qualified names) not yet matched to every peer
        this node sees (:func:`tse_bringup.graph_links.unmatched_links`)."""
        from tse_bringup.graph_links import unmatched_links
        node = self.client.node
        own = {f'{node.get_namespace().rstrip("/")}/{node.get_name()}'}
        return unmatched_links({k: v for k, v in self.links.items() if k not in own}, nodes,
                               node.count_subscribers, node.count_publishers)

    def wait_links_matched(self, nodes: tuple[str, ...], timeout_s: float) -> float:
        """Wait until :meth:`unmatched_links` is empty; raise naming what is left."""
        t0 = time.monotonic()
        while True:
            left = self.unmatched_links(nodes)
            if not left:
                return time.monotonic() - t0
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f'graph links not matched within {timeout_s} s: '
                                   + '; '.join(left[:8]) + (' ...' if len(left) > 8 else ''))
            self.client.spin(0.05)

    def abs(self, name: str) -> str:
        return name if name.startswith('/') else f'{self.ns}/{name}'

    def sim_time_s(self) -> float:
        return self.client.node.get_clock().now().nanoseconds * 1e-9

    def recorder_subscribed(self, topics: tuple[str, ...],
                            published: tuple[str, ...] = ()) -> bool:
        """The recorder subscribes to every one of ``topics`` and of ``published`` that has
        a publisher (a measurement the simulator's profile publishes)."""
        node = self.client.node
        extra = tuple(t for t in published if node.count_publishers(self.abs(t)) > 0)
        for t in dict.fromkeys((*topics, *extra)):
            infos = node.get_subscriptions_info_by_topic(self.abs(t))
            if not any(i.node_name == RECORDER_NODE for i in infos):
                return False
        return True

    def get_param(self, node: str, param: str) -> Any:
        """A parameter of a running node, or None when it has none or does not answer."""
        try:
            values = self.client.get_parameters(self.abs(node), [param], timeout_s=5.0)
        except Exception:     # noqa: BLE001 - no such node or service: the caller falls back
            return None
        return values[0] if values else None

    def set_param(self, node: str, param: str, value: Any) -> tuple[bool, str]:
        res = self.client.set_parameters(self.abs(node), {param: value})[0]
        return bool(res.successful), res.reason

    def prepare(self, actions: tuple[Action, ...], timeout_s: float) -> None:
        """Create the publishers of every publish action and wait until each is matched.

        A message published before discovery has matched the subscriber is lost, so this runs
        before the simulator is un-paused.
        """
        from std_msgs.msg import Float64
        for action in actions:
            if action.kind == 'publish':
                topic = self.abs(action.spec['topic'])
                if topic not in self._pubs:
                    self._pubs[topic] = self.client.node.create_publisher(Float64, topic, 10)
        for topic, pub in self._pubs.items():
            self.client.wait_until(lambda p=pub: p.get_subscription_count() > 0, timeout_s,
                                   what=f'a subscriber of {topic}')

    def do(self, action: Action) -> tuple[bool, str]:
        s = action.spec
        if action.kind == 'set':
            return self.set_param(s['node'], s['param'], s['value'])
        if action.kind == 'publish':
            from std_msgs.msg import Float64
            self._pubs[self.abs(s['topic'])].publish(Float64(data=float(s['value'])))
            return True, ''
        from std_srvs.srv import SetBool, Trigger
        if s['type'] == 'SetBool':
            res = self.client.call(SetBool, self.abs(s['service']),
                                   SetBool.Request(data=bool(s.get('data', True))))
        else:
            res = self.client.call(Trigger, self.abs(s['service']), Trigger.Request())
        return bool(res.success), res.message

    def close(self) -> None:
        self.client.close()


def _progress(done_s: float, total_s: float, wall_s: float, stream=sys.stderr) -> None:
    frac = min(1.0, done_s / total_s) if total_s > 0 else 1.0
    bar = '#' * int(frac * 30)
    rtf = done_s / wall_s if wall_s > 0 else 0.0
    stream.write(f'\r  [{bar:<30}] {frac * 100:5.1f} %  sim {done_s:7.1f}/{total_s:.0f} s  '
                 f'x{rtf:5.1f}')
    stream.flush()


def run_summary(run: ScenarioRun) -> dict[str, Any]:
    """The ``metrics.json`` of a finished run: metrics, run checks and the counted verdict."""
    return {'scenario': run.scenario.name, 'controller': run.scenario.controller,
            'seed': run.seed, 'sim_time_s': round(run.sim_time_s, 1),
            'wall_time_s': round(run.wall_time_s, 1), 'bag': str(run.bag_path),
            'links_wait_s': None if run.links_wait_s is None else round(run.links_wait_s, 2),
            'figures': [str(f) for f in run.figures], 'actions': run.actions_done,
            'valid': run.valid,
            # the verdict that counts: an invalid run meets no target, whatever its report
            'targets_met': {k: bool(v) and run.valid
                            for k, v in run.metrics.get('targets_met', {}).items()},
            'failed_checks': [c['name'] for c in run.failed_checks],
            'run_checks': run.run_checks, 'metrics': run.metrics}


def _controller_period(launch: Any) -> float | None:
    """The controller's ``ts_s`` from its params files and inline parameters, if stated."""
    from tse_bringup.graph_description import _params_file_values
    value = None
    for f in launch.params_files:
        value = _params_file_values(f, launch.name).get('ts_s', value)
    value = launch.parameters.get('ts_s', value)
    return None if value is None else float(value)


def _run_checks(run: ScenarioRun, graph: GraphDescription, names: set[str], log_path: Path):
    """The run checks of a finished run (:func:`tse_bringup.run_validity.check_run_bag`)."""
    from tse_bringup.run_validity import check_run_bag, sim_final_from_log
    controllers = graph.controllers
    ctrl = controllers[0] if controllers else None
    return check_run_bag(
        run.bag_path, graph.namespace, run_start_s=run.sim_start_s, run_end_s=run.sim_end_s,
        controller=ctrl.name if ctrl is not None else None,
        controller_period_s=(run.controller_period_s or _controller_period(ctrl))
        if ctrl is not None else None,
        has_simulator=SIM_NODE in names, sim_node=SIM_NODE,
        sim_final=sim_final_from_log(log_path, SIM_NODE),
        real_time_factor=float(run.scenario.real_time_factor), recorder=RECORDER_NODE)


def _recorded(operator: '_Operator', topics: tuple[str, ...], namespace: str
              ) -> tuple[str, ...]:
    """The ``topics`` the running recorder's ``topics`` patterns select (all of them when
    the recorder does not answer)."""
    from tse_bringup.bag_writer import TopicSelection
    patterns = operator.get_param(RECORDER_NODE, 'topics')
    if not patterns:
        return topics
    selection = TopicSelection(tuple(patterns), namespace or '/')
    return tuple(t for t in topics if selection.selects(operator.abs(t)))


def run_scenario(scenario: Scenario, run_dir: Path, *, domain_id: int, seed: int = 0,
                 namespace: str | None = None, progress: bool = True,
                 extra_overrides: dict[str, dict[str, Any]] | None = None,
                 log_sink: Any = None) -> ScenarioRun:
    """Run ``scenario`` once; return the run with its metrics (see module docstring)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    graph = GraphDescription.load(scenario.graph)
    names = {n.name for n in graph.nodes}
    overrides: dict[str, dict[str, Any]] = {}
    for node, params in scenario.overrides.items():
        overrides.setdefault(node, {}).update(params)
    if SIM_NODE in names:
        overrides.setdefault(SIM_NODE, {}).update(
            {'real_time_factor': float(scenario.real_time_factor), 'seed': int(seed),
             'start_paused': True})
    if RECORDER_NODE in names:
        overrides.setdefault(RECORDER_NODE, {}).update(
            {'output_dir': str(run_dir), 'bag_name': 'bag'})
    for node, params in (extra_overrides or {}).items():
        overrides.setdefault(node, {}).update(params)
    graph = graph.with_overrides(overrides, namespace=namespace)
    run = ScenarioRun(scenario=scenario, run_dir=run_dir, bag_path=run_dir / 'bag', seed=seed,
                      namespace=graph.namespace)
    log_path = run_dir / 'graph.log'
    log_file = open(log_path, 'w', encoding='utf-8')
    sink = log_sink if log_sink is not None else (lambda line: log_file.write(line + '\n'))
    launcher = GraphLauncher(graph, domain_id=domain_id, use_sim_time=True, log_sink=sink)
    operator = None
    t_wall0 = time.monotonic()
    try:
        launcher.start()
        launcher.wait_ready(scenario.ready_timeout_s)
        operator = _Operator(domain_id, graph.namespace)
        client = operator.client
        if RECORDER_NODE in names:
            # every measurement, not only the four the reports need: a topic the recorder
            # subscribes to after the start misses its first seconds (the run checks fail)
            # ... of those the recorder is configured to record (a scenario may narrow them)
            from tse_bringup.run_validity import MEASUREMENT_TOPICS
            published = (_recorded(operator, MEASUREMENT_TOPICS, graph.namespace)
                         if SIM_NODE in names else ())
            client.wait_until(lambda: operator.recorder_subscribed(SIM_TOPICS, published),
                              scenario.ready_timeout_s, what='recorder subscribed')
        operator.prepare(scenario.actions, scenario.ready_timeout_s)
        run.links_wait_s = operator.wait_links_matched(tuple(
            f"{(n.namespace or graph.namespace).rstrip('/')}/{n.name}" for n in graph.nodes),
            scenario.ready_timeout_s)
        if graph.controllers:
            ts = operator.get_param(graph.controllers[0].name, 'ts_s')
            if isinstance(ts, (int, float)) and not isinstance(ts, bool) and ts > 0:
                run.controller_period_s = float(ts)
        if SIM_NODE in names:
            ok, reason = operator.set_param(SIM_NODE, 'start_paused', False)
            if not ok:
                raise RuntimeError(f'cannot start the simulator: {reason}')
        client.wait_until(lambda: operator.sim_time_s() > 0.0, 30.0, what='sim clock')
        t_sim0 = operator.sim_time_s()
        t_wall0 = time.monotonic()
        pending = list(scenario.actions)
        last_progress = 0.0
        while True:
            launcher.check()
            client.spin(0.02)
            elapsed = operator.sim_time_s() - t_sim0
            while pending and pending[0].t_s <= elapsed:
                action = pending.pop(0)
                ok, reason = operator.do(action)
                retry_until = time.monotonic() + 5.0
                while not ok and action.kind == 'call' and time.monotonic() < retry_until:
                    # A controller refuses AUTO until its inputs are fresh; right after the
                    # start its first samples may still be on their way: ask again.
                    client.spin(0.2)
                    ok, reason = operator.do(action)
                run.actions_done.append({'t_s': round(elapsed, 2), 'action': action.describe(),
                                         'ok': ok, 'reason': reason})
                if not ok:
                    raise RuntimeError(f'action {action.describe()} rejected: {reason}')
            now = time.monotonic()
            if progress and now - last_progress > 1.0:
                _progress(elapsed, scenario.duration_s, now - t_wall0)
                last_progress = now
            if elapsed >= scenario.duration_s:
                break
        run.sim_time_s = elapsed
        run.sim_start_s, run.sim_end_s = t_sim0, t_sim0 + elapsed
        run.wall_time_s = time.monotonic() - t_wall0
        if progress:
            _progress(elapsed, scenario.duration_s, run.wall_time_s)
            sys.stderr.write('\n')
    finally:
        if operator is not None:
            operator.close()
        launcher.close()
        log_file.close()
    report = scenario.report_function()
    if report is not None:
        run.metrics = dict(report(run) or {})
    if RECORDER_NODE in names:
        checks = _run_checks(run, graph, names, log_path)
        run.run_checks, run.valid = checks.as_dict(), checks.valid
    summary = run_summary(run)
    (run_dir / 'metrics.json').write_text(json.dumps(summary, indent=2, default=float))
    return run
