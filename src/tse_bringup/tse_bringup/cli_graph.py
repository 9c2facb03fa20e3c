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

__all__ = ['register_up', 'register_graphs', 'parse_overrides', 'start_graph', 'ready_line',
           'controller_lines']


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


def start_graph(graph: str, argv: list[str] | None = None) -> int:
    """Start script body: ``tse up GRAPH`` with the script's own command-line options."""
    parser = argparse.ArgumentParser(prog=f'start_{graph}', description=f'Start the {graph} '
                                     'graph (same options as `tse up`).')
    sub = parser.add_subparsers(dest='command')
    register_up(sub)
    args = parser.parse_args(['up', graph, *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)
