"""``tse scenario``: run a named scenario on the full node graph and print its metrics."""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

from tse_bringup.scenario import Scenario, ScenarioError, shipped_scenarios
from tse_bringup.seed_summary import SeedOutcome, results_page, summarise

__all__ = ['register', 'default_run_root', 'EXIT_FAILED', 'EXIT_INVALID']

EXIT_FAILED = 1     # a seed failed (a node died, the report raised)
EXIT_INVALID = 3    # every seed ran, but one failed its run checks
_EPILOG = ('Every run checks itself (controller steps against sim time, every measurement '
           'in time, recorded against published counts, the bag reaching the end of the '
           "run, stamps in order); metrics.json holds 'run_checks' and 'valid'. An invalid "
           'seed counts as not meeting any target and is left out of the mean and range. '
           'Exit codes: 0 every seed ran and is valid; 1 a seed failed; 2 bad arguments or '
           'scenario; 3 no seed failed but one is invalid. --robustness has its own (see '
           'its group).')
EXIT_ROBUSTNESS = ('With --robustness the exit code says whether the Monte Carlo ran and '
                   'reported, not whether every draw met its targets (the fractions are the '
                   'result): 0 every draw was run or rejected as unstable (counted) and the '
                   'report written; 1 a drawn plant\'s run raised (reported, counted as '
                   'meeting no target); 2 bad arguments, scenario or model; 4 the fraction of '
                   'run draws meeting all targets is below --require-fraction.')


def default_run_root() -> Path:
    """Where runs go unless --out says otherwise: ``$TSE_RUNS`` or ``./runs``."""
    return Path(os.environ.get('TSE_RUNS', 'runs')).resolve()


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``tse scenario``."""
    p = subparsers.add_parser(
        'scenario', help='run a named scenario on the full node graph, print metrics JSON',
        description='Run a scenario (see --list) with every node as its own process in '
        'accelerated sim time; writes the bag, figures and metrics.json under --out and prints '
        'the metrics as JSON.', epilog=_EPILOG)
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
    p.add_argument('--results-dir', type=Path, metavar='DIR',
                   help='also write scenario_<name>_<controller>.md/.json (metrics of every '
                   'seed, mean, range, targets met k of n) and the first seed\'s figure '
                   'into DIR, e.g. docs/results')
    g = p.add_argument_group(
        'robustness (Monte Carlo, no ROS)',
        'With --robustness N the scenario is not run on the node graph: N plants are drawn '
        'from the identified parameter covariance, each run in the pure-Python ch. 6 loop '
        '(tse_mpc.robustness) with the controller on its nominal model; for speed_range and '
        'the ch. 7 controllers (npi, nmpc_global, ...) the local models of Table 7.1 are drawn '
        'and every draw runs the controller and the n-PI (tse_bringup.robustness_ch7). Prints '
        'a line per draw and the fraction of draws meeting each target, writes '
        'robustness.json under --out and, with --results-dir, '
        'robustness_<name>_<controller>.md/.json. --seed seeds the draws, --duration shortens '
        'the runs, --controller picks the graph controller. '
        + EXIT_ROBUSTNESS)
    g.add_argument('--robustness', type=int, metavar='N',
                   help='run N Monte-Carlo draws instead of the graph')
    g.add_argument('--model', action='append', metavar='FIT',
                   help='uncertain channels, repeatable: a tse-ident fit --save JSON (its '
                   'covariance) or a tse-model/1 file with std (diagonal); default the thesis '
                   'tables\' standard errors (thesis_ch6_tables_std)')
    g.add_argument('--nominal-model', default='thesis_ch6', metavar='MODEL',
                   help="the plant's channels not drawn, and the controller's model for "
                   'mpc and pi (a graph controller such as mpc_tuned keeps its own model_file;'
                   ' default thesis_ch6)')
    g.add_argument('--scale', type=float, default=1.0,
                   help='multiply the standard errors (default 1)')
    g.add_argument('--no-noise', action='store_true', help='no sensor noise on T_m and P_m')
    g.add_argument('--require-fraction', type=float, metavar='F',
                   help='exit 4 when the fraction of run draws meeting all targets is below F')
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
    if getattr(args, 'robustness', None) is not None:
        from tse_bringup import robustness_run

        root = (args.out or default_run_root()) / scenario.name / (
            f"robustness-{scenario.controller or 'run'}-{time.strftime('%Y%m%d-%H%M%S')}")
        return robustness_run.run(args, scenario, root)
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
    outcomes: list[SeedOutcome] = []
    lease = None
    domain = args.domain_id
    if domain is None:
        lease = claim_domain_id(1, 101)
        domain = lease.domain_id
    page_command = getattr(args, 'command_line', None)
    load_start = os.getloadavg()
    try:
        for seed in range(args.seed, args.seed + args.seeds):
            print(f'[tse] scenario {scenario.name} ({scenario.controller or "-"}), seed {seed}, '
                  f'x{scenario.real_time_factor:g}, {scenario.duration_s:.0f} s sim',
                  file=sys.stderr)
            started = time.monotonic()
            try:
                run = run_scenario(scenario, root / f'seed{seed}', domain_id=domain, seed=seed,
                                   namespace=args.namespace, progress=not args.quiet,
                                   extra_overrides=overrides)
            except Exception as exc:      # noqa: BLE001 - a failed seed is reported, not dropped
                outcomes.append(SeedOutcome(seed, error=f'{type(exc).__name__}: {exc}',
                                            run_dir=str(root / f'seed{seed}'),
                                            wall_time_s=time.monotonic() - started))
                print(f'[tse] seed {seed} FAILED: {type(exc).__name__}: {exc}', file=sys.stderr)
                continue
            outcomes.append(SeedOutcome(seed, run.metrics, run_dir=str(run.run_dir),
                                        bag=str(run.bag_path),
                                        figures=[str(f) for f in run.figures],
                                        wall_time_s=run.wall_time_s, valid=run.valid,
                                        failed_checks=run.failed_checks))
            if not run.valid:
                print(f'[tse] seed {seed} INVALID: run checks failed:', file=sys.stderr)
                from tse_bringup.run_validity import Check
                for c in run.failed_checks:
                    print('  ' + Check(c['name'], c['passed'], c['figures'],
                                       c['threshold']).describe(), file=sys.stderr)
            print(f'[tse] bag: {run.bag_path}', file=sys.stderr)
            for f in run.figures:
                print(f'[tse] figure: {f}', file=sys.stderr)
    finally:
        if lease is not None:
            lease.release()
    out = summarise(scenario.name, scenario.controller, outcomes)
    root.mkdir(parents=True, exist_ok=True)
    (root / 'summary.json').write_text(json.dumps(out, indent=2, default=float))
    print(json.dumps(out, indent=2, default=float))
    if args.results_dir:
        page = results_page(out, command=page_command, started_load=load_start)
        first = next((o for o in outcomes if o.counted and o.figures), None) or next(
            (o for o in outcomes if o.ok and o.figures), None)
        if first is not None:
            src = Path(first.figures[0])
            args.results_dir.mkdir(parents=True, exist_ok=True)
            dst = args.results_dir / f'{page.name}.png'
            shutil.copyfile(src, dst)
            page.figure(dst, f'{scenario.name}, seed {first.seed}', args.results_dir)
        print(f'[tse] results: {page.write(args.results_dir, out)}', file=sys.stderr)
    if out['invalid_seeds']:
        print(f"[tse] invalid seeds (run checks failed): {out['invalid_seeds']} of "
              f"{out['seeds']}", file=sys.stderr)
    if out['failed_seeds']:
        print(f"[tse] failed seeds: {out['failed_seeds']} of {out['seeds']}", file=sys.stderr)
        return EXIT_FAILED
    if out['invalid_seeds']:
        return EXIT_INVALID
    return 0
