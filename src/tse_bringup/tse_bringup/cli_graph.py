"""``tse up`` and ``tse graphs``: start scripts for the shipped node graphs."""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from tse_bringup.graph_description import (
    GraphDescription, GraphError, enable_command, shipped_graphs)
from tse_bringup.launcher import (
    ClockConflict, GraphLauncher, GraphNotReady, NodeDied, StopRequested)
from tse_bringup.middleware import MiddlewareConfigError

__all__ = ['register_up', 'register_graphs', 'register_graph_diagram', 'parse_overrides',
           'start_graph', 'ready_line', 'controller_lines', 'graph_topic_tables',
           'running_graph_chart']


def parse_overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """``['node.param=value', ...]`` -> {node: {param: value}} (values parsed as YAML)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, raw = item.partition('=')
        node, dot, param = key.partition('.')
        if not sep or not dot or not node or not param:
            raise GraphError(f'--set {item!r}: expected NODE.PARAM=VALUE')
        out.setdefault(node, {})[param] = yaml.safe_load(raw)
    return out


def register_up(subparsers: argparse._SubParsersAction) -> None:
    """Add ``tse up``."""
    p = subparsers.add_parser(
        'up', help='bring a node graph up (each node its own process) until Ctrl-C',
        description='Start every node of GRAPH as its own process over the loopback DDS '
        'profile, wait until all are discoverable and publishing, prefix their output, and '
        'stop them all on Ctrl-C/SIGTERM. Exits non-zero naming the node if one dies.')
    p.add_argument('graph', help='shipped graph name (see `tse graphs`) or a YAML file')
    p.add_argument('--namespace', '-n', help='namespace of the graph (default from the file, '
                   'e.g. tse; use line1/tse to run several extruders side by side)')
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: environment)')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='parameter override, repeatable')
    p.add_argument('--without', action='append', default=[], metavar='NODE',
                   help='leave a node out, repeatable')
    p.add_argument('--sim-time', action=argparse.BooleanOptionalAction, default=True,
                   help='set use_sim_time on every node (the simulator publishes /clock)')
    clock = p.add_mutually_exclusive_group()
    clock.add_argument('--private-clock', dest='private_clock', action='store_const',
                       const=True, default=None,
                       help='remap /clock to <namespace>/clock (the default whenever the '
                       'namespace is not tse: several simulated lines side by side in one '
                       'domain)')
    clock.add_argument('--shared-clock', dest='private_clock', action='store_const',
                       const=False, help='keep /clock even under another namespace (refused '
                       'when another simulator already publishes it)')
    p.add_argument('--ready-timeout', type=float, default=60.0, help='seconds (default 60)')
    p.add_argument('--duration', type=float, default=0.0,
                   help='stop this many wall seconds after the graph is ready (0 = until '
                   'Ctrl-C); a node death or a signal still stops it at once')
    p.add_argument('--log-dir', type=Path, help='also write each node log to DIR/<node>.log')
    p.set_defaults(func=_run_up)


def controller_lines(graph: GraphDescription, domain_id: int | None = None) -> list[str]:
    """One sentence per controller: its start mode and the exact command that switches it."""
    out = []
    for node in graph.controllers:
        ns = node.namespace or graph.namespace
        if node.start_mode == 'auto':
            out.append(f'controller {node.name} starts in AUTO (start_auto); MANUAL: '
                       + enable_command(ns, node.name, auto=False, domain_id=domain_id))
        else:
            out.append(f'controller {node.name} starts in MANUAL; enable AUTO: '
                       + enable_command(ns, node.name, auto=True, domain_id=domain_id))
    return out


def ready_line(launcher: GraphLauncher, took_s: float) -> str:
    """The line ``tse up`` prints when the graph is ready (pids, clock, controllers)."""
    graph = launcher.graph
    env_domain = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    shell_domain = None if launcher.domain_id == env_domain else launcher.domain_id
    pids = ', '.join(f'{n}={pid}' for n, pid in launcher.pids().items())
    parts = [f'[launcher] graph {graph.name} ready in {took_s:.1f} s under {graph.namespace} '
             f'(domain {launcher.domain_id}): {pids}']
    if graph.publishes_clock and launcher.use_sim_time:
        parts.append(f'sim time on {launcher.clock_topic}')
    parts.extend(controller_lines(graph, shell_domain))
    return '; '.join(parts)


def _run_up(args: argparse.Namespace) -> int:
    try:
        graph = GraphDescription.load(args.graph).with_overrides(
            parse_overrides(args.set), namespace=args.namespace, without=tuple(args.without))
        launcher = GraphLauncher(graph, domain_id=args.domain_id, use_sim_time=args.sim_time,
                                 log_dir=args.log_dir, private_clock=args.private_clock)
    except (GraphError, MiddlewareConfigError) as exc:
        print(f'tse up: {exc}', file=sys.stderr)
        return 2
    stop = threading.Event()

    def _on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code = 0
    try:
        launcher.start(stop)
        took = launcher.wait_ready(args.ready_timeout, stop_event=stop)
        print(ready_line(launcher, took), flush=True)
        launcher.supervise(stop, duration_s=args.duration if args.duration > 0 else None)
        print('[launcher] stopping', flush=True)
    except StopRequested as exc:
        print(f'[launcher] {exc}', flush=True)
    except ClockConflict as exc:
        print(f'tse up: refusing to start: {exc}', file=sys.stderr, flush=True)
        code = 2
    except (NodeDied, GraphNotReady) as exc:
        print(f'[launcher] {exc}', file=sys.stderr, flush=True)
        code = 1
    finally:
        t0 = time.monotonic()
        codes = launcher.stop()
        launcher.close()
        for s, h in old.items():
            signal.signal(s, h)
        print(f'[launcher] all nodes stopped in {time.monotonic() - t0:.1f} s: {codes}',
              flush=True)
    return code


def register_graphs(subparsers: argparse._SubParsersAction) -> None:
    """Add ``tse graphs``."""
    p = subparsers.add_parser('graphs', help='list the shipped node graphs',
                              description='List the shipped graph descriptions.')
    p.add_argument('--verbose', '-v', action='store_true', help='also list nodes')
    p.set_defaults(func=_run_graphs)


def _run_graphs(args: argparse.Namespace) -> int:
    for name, path in shipped_graphs().items():
        try:
            g = GraphDescription.load(path)
        except GraphError as exc:
            print(f'{name}: BROKEN: {exc}')
            continue
        print(f'{name}: {g.description}')
        if args.verbose:
            for n in g.nodes:
                mode = f', starts in {n.start_mode.upper()}' if n.start_mode else ''
                print(f'    {n.name} ({n.module}{mode})')
    return 0


DEFAULT_SETTLE_S = 3.0
DIAGRAM_RECORDER_DISCOVERY_S = 0.2


def register_graph_diagram(subparsers: argparse._SubParsersAction) -> None:
    """Add ``tse graph-diagram``."""
    p = subparsers.add_parser(
        'graph-diagram', help='start a graph and print it as a Mermaid flowchart',
        description='Start GRAPH, read what every node publishes and subscribes from the '
        'running ROS graph, stop it, and print a Mermaid flowchart (node -> node, labelled '
        'with the topics). Paste it into Markdown between ```mermaid fences.')
    p.add_argument('graph', help='shipped graph name (see `tse graphs`) or a YAML file')
    p.add_argument('--without', action='append', default=[], metavar='NODE',
                   help='leave a node out, repeatable')
    p.add_argument('--collapse-over', type=int, default=8, metavar='N',
                   help='a node subscribing to more than N topics gets one dashed edge per '
                   'publisher with the count (default 8: the recorder)')
    p.add_argument('--settle', type=float, default=DEFAULT_SETTLE_S, metavar='S',
                   help='the tables must stay unchanged this long (s, default '
                   f'{DEFAULT_SETTLE_S:g}: longer than discovery takes on a loaded host)')
    p.add_argument('--output', '-o', type=Path, help='write the chart here too')
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free one)')
    p.set_defaults(func=_run_graph_diagram)


def graph_topic_tables(launcher: GraphLauncher, settle_s: float = DEFAULT_SETTLE_S,
                       timeout_s: float = 60.0
                       ) -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(node -> published topics, node -> subscribed topics) of the running graph.

    Polled until the readings stay unchanged for ``settle_s`` (discovery takes 0.02-3 s, so
    a shorter quiet spell can end before a late endpoint shows up). Raises
    :class:`GraphNotReady` when they have not settled within ``timeout_s``: an unsettled
    table would draw a graph that is not the running one.
    """
    from tse_bringup.graph_probe import GraphProbe

    probe = GraphProbe(launcher.domain_id, node_name='tse_graph_diagram')
    try:
        def read():
            pubs, subs = {}, {}
            for n in launcher.graph.nodes:
                ns = n.namespace or launcher.graph.namespace
                ns = '/' + ns.strip('/')
                try:
                    pubs[n.name] = {t for t, _ in probe.node.get_publisher_names_and_types_by_node(
                        n.name, ns)}
                    subs[n.name] = {t for t, _ in
                                    probe.node.get_subscriber_names_and_types_by_node(n.name, ns)}
                except Exception:       # noqa: BLE001 - node not discovered yet (NodeNameNonExistentError)
                    pubs[n.name], subs[n.name] = set(), set()
            return pubs, subs

        deadline = time.monotonic() + timeout_s
        last = read()
        stable_since = time.monotonic()
        while time.monotonic() < deadline:
            probe.spin(0.1)
            now = read()
            # every rclpy node publishes /rosout: no publisher yet means not discovered yet
            if now != last or not all(now[0].values()):
                last, stable_since = now, time.monotonic()
            elif time.monotonic() - stable_since >= settle_s:
                return last
        raise GraphNotReady(f'the topic tables of {launcher.graph.name} did not stay unchanged '
                            f'for {settle_s:g} s within {timeout_s:g} s')
    finally:
        probe.close()


def running_graph_chart(graph: GraphDescription, domain_id: int, collapse_over: int = 8,
                        settle_s: float = DEFAULT_SETTLE_S) -> str:
    """Start ``graph`` on ``domain_id``, read its topic tables, stop it; the Mermaid chart.

    A recorder of the graph records into a scratch directory that is removed afterwards and
    searches for topics every ``DIAGRAM_RECORDER_DISCOVERY_S`` (its subscriptions follow the
    other nodes' publishers one search later; the table must not settle in between).
    Raises what :class:`GraphLauncher` raises when the graph does not come up.
    """
    import tempfile

    from tse_bringup.graph_diagram import mermaid_flowchart

    with tempfile.TemporaryDirectory(prefix='tse_graph_diagram_') as scratch:
        recorders = {n.name: {'output_dir': scratch,
                              'discovery_period_s': DIAGRAM_RECORDER_DISCOVERY_S}
                     for n in graph.nodes if n.module == 'tse_bringup.recorder_node'}
        running = graph.with_overrides(recorders)
        launcher = GraphLauncher(running, domain_id=domain_id, use_sim_time=True,
                                 log_sink=lambda line: None)
        try:
            launcher.start()
            launcher.wait_ready(60.0)
            pubs, subs = graph_topic_tables(launcher, settle_s=settle_s)
        finally:
            launcher.stop()
            launcher.close()
    return mermaid_flowchart(pubs, subs, namespace=graph.namespace,
                             collapse_over=collapse_over)


def _run_graph_diagram(args: argparse.Namespace) -> int:
    from tse_bringup.testing.ros_processes import claim_domain_id

    try:
        graph = GraphDescription.load(args.graph).with_overrides(
            without=tuple(args.without))
    except GraphError as exc:
        print(f'tse graph-diagram: {exc}', file=sys.stderr)
        return 2
    lease = claim_domain_id(1, 101) if args.domain_id is None else None
    domain = args.domain_id if lease is None else lease.domain_id
    try:
        chart = running_graph_chart(graph, domain, args.collapse_over, args.settle)
    except (GraphNotReady, NodeDied, ClockConflict, MiddlewareConfigError) as exc:
        print(f'tse graph-diagram: {exc}', file=sys.stderr)
        return 1
    finally:
        if lease is not None:
            lease.release()
    if args.output:
        args.output.write_text(chart, encoding='utf-8')
    print(chart, end='')
    return 0


def start_graph(graph: str, argv: list[str] | None = None) -> int:
    """Start script body: ``tse up GRAPH`` with the script's own command-line options."""
    parser = argparse.ArgumentParser(prog=f'start_{graph}', description=f'Start the {graph} '
                                     'graph (same options as `tse up`).')
    sub = parser.add_subparsers(dest='command')
    register_up(sub)
    args = parser.parse_args(['up', graph, *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)
