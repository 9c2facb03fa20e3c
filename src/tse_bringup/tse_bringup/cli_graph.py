"""``tse up`` and ``tse graphs``: start scripts for the shipped node graphs."""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from tse_bringup.graph_description import GraphDescription, GraphError, shipped_graphs
from tse_bringup.launcher import GraphLauncher, GraphNotReady, NodeDied
from tse_bringup.middleware import MiddlewareConfigError

__all__ = ['register_up', 'register_graphs', 'parse_overrides', 'start_graph']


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
    p.add_argument('--private-clock', action='store_true',
                   help='remap /clock to <namespace>/clock (several simulated lines side by '
                   'side in one domain)')
    p.add_argument('--ready-timeout', type=float, default=60.0, help='seconds (default 60)')
    p.add_argument('--duration', type=float, default=0.0,
                   help='stop after this many wall seconds (0 = until Ctrl-C)')
    p.add_argument('--log-dir', type=Path, help='also write each node log to DIR/<node>.log')
    p.set_defaults(func=_run_up)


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
        launcher.start()
        took = launcher.wait_ready(args.ready_timeout)
        print(f'[launcher] graph {graph.name} ready in {took:.1f} s under {graph.namespace} '
              f'(domain {launcher.domain_id}): ' + ', '.join(
                  f'{n}={pid}' for n, pid in launcher.pids().items()), flush=True)
        if args.duration > 0:
            threading.Timer(args.duration, stop.set).start()
        launcher.supervise(stop)
        print('[launcher] stopping', flush=True)
    except NodeDied as exc:
        print(f'[launcher] {exc}', file=sys.stderr, flush=True)
        code = 1
    except GraphNotReady as exc:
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
                print(f'    {n.name} ({n.module})')
    return 0


def start_graph(graph: str, argv: list[str] | None = None) -> int:
    """Start script body: ``tse up GRAPH`` with the script's own command-line options."""
    parser = argparse.ArgumentParser(prog=f'start_{graph}', description=f'Start the {graph} '
                                     'graph (same options as `tse up`).')
    sub = parser.add_subparsers(dest='command')
    register_up(sub)
    args = parser.parse_args(['up', graph, *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)
