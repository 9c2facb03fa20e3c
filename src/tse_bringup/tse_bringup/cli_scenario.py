"""``tse scenario``: run a named scenario on the full node graph and print its metrics."""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from tse_bringup.scenario import Scenario, ScenarioError, shipped_scenarios

__all__ = ['register', 'aggregate_metrics', 'default_run_root']


def default_run_root() -> Path:
    """Where runs go unless --out says otherwise: ``$TSE_RUNS`` or ``./runs``."""
    return Path(os.environ.get('TSE_RUNS', 'runs')).resolve()


def _flatten(d: dict[str, Any], prefix: str = '') -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in d.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flatten(v, key + '.'))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[key] = float(v)
    return out


def aggregate_metrics(per_seed: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean, standard deviation, min and max over seeds of every numeric metric."""
    flat = [_flatten(m) for m in per_seed]
    keys = sorted(set().union(*flat)) if flat else []
    out = {}
    for k in keys:
        vals = [f[k] for f in flat if k in f and math.isfinite(f[k])]
        if not vals:
            continue
        mean = sum(vals) / len(vals)
        var = sum((v - mean) ** 2 for v in vals) / (len(vals) - 1) if len(vals) > 1 else 0.0
        out[k] = {'mean': mean, 'std': math.sqrt(var), 'min': min(vals), 'max': max(vals),
                  'n': len(vals)}
    return out


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``tse scenario``."""
    p = subparsers.add_parser(
        'scenario', help='run a named scenario on the full node graph, print metrics JSON',
        description='Run a scenario (see --list) with every node as its own process in '
        'accelerated sim time; writes the bag, figures and metrics.json under --out and prints '
        'the metrics as JSON.')
    p.add_argument('name', nargs='?', help='scenario name or YAML file')
    p.add_argument('--list', action='store_true', help='list shipped scenarios')
    p.add_argument('--controller', help='controller variant (e.g. mpc or pi)')
    p.add_argument('--seeds', type=int, default=1, help='run seeds 0..N-1 (default 1)')
    p.add_argument('--seed', type=int, default=0, help='first seed (default 0)')
    p.add_argument('--rtf', type=float, help='real-time factor (default from the scenario)')
    p.add_argument('--duration', type=float, help='sim seconds (default from the scenario)')
    p.add_argument('--out', type=Path, help='run directory root (default ./runs)')
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free one)')
    p.add_argument('--namespace', help='graph namespace (default from the graph)')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='parameter override for a node of the graph, repeatable '
                   '(e.g. mpc.model_file=identified.yaml)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    if args.list or not args.name:
        for name, path in shipped_scenarios().items():
            try:
                s = Scenario.load(path)
                print(f'{name}: {s.description}')
            except ScenarioError as exc:
                print(f'{name}: BROKEN: {exc}')
        return 0
    try:
        scenario = Scenario.load(args.name, controller=args.controller)
    except ScenarioError as exc:
        print(f'tse scenario: {exc}', file=sys.stderr)
        return 2
    if args.rtf:
        scenario = replace(scenario, real_time_factor=args.rtf)
    if args.duration:
        scenario = replace(scenario, duration_s=args.duration)
    from tse_bringup.cli_graph import parse_overrides
    from tse_bringup.graph_description import GraphError
    from tse_bringup.scenario_runner import run_scenario

    try:
        overrides = parse_overrides(args.set)
    except GraphError as exc:
        print(f'tse scenario: {exc}', file=sys.stderr)
        return 2
    from tse_bringup.testing.ros_processes import claim_domain_id

    root = (args.out or default_run_root()) / scenario.name / (
        f"{scenario.controller or 'run'}-{time.strftime('%Y%m%d-%H%M%S')}")
    per_seed = []
    results = []
    lease = None
    domain = args.domain_id
    if domain is None:
        lease = claim_domain_id(1, 101)
        domain = lease.domain_id
    try:
        for seed in range(args.seed, args.seed + args.seeds):
            print(f'[tse] scenario {scenario.name} ({scenario.controller or "-"}), seed {seed}, '
                  f'x{scenario.real_time_factor:g}, {scenario.duration_s:.0f} s sim',
                  file=sys.stderr)
            run = run_scenario(scenario, root / f'seed{seed}', domain_id=domain, seed=seed,
                               namespace=args.namespace, progress=not args.quiet,
                               extra_overrides=overrides)
            per_seed.append(run.metrics)
            results.append({'seed': seed, 'run_dir': str(run.run_dir), 'bag': str(run.bag_path),
                            'figures': [str(f) for f in run.figures],
                            'wall_time_s': round(run.wall_time_s, 1), 'metrics': run.metrics})
            print(f'[tse] bag: {run.bag_path}', file=sys.stderr)
            for f in run.figures:
                print(f'[tse] figure: {f}', file=sys.stderr)
    finally:
        if lease is not None:
            lease.release()
    out: dict[str, Any] = {'scenario': scenario.name, 'controller': scenario.controller,
                           'runs': results}
    if len(per_seed) > 1:
        out['aggregate'] = aggregate_metrics(per_seed)
    (root / 'summary.json').write_text(json.dumps(out, indent=2, default=float))
    print(json.dumps(out, indent=2, default=float))
    return 0
