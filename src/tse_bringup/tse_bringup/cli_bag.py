"""``tse record``, ``tse export``, ``tse recover`` and ``tse bag-info``.

Each ``register_*`` adds one subcommand to the ``tse`` parser (entry-point group
``tse.commands``). Only ``record`` imports ROS, and only when it runs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

__all__ = ['register_record', 'register_export', 'register_recover', 'register_bag_info',
           'record_ros_args']


# -- tse record -------------------------------------------------------------------------------

def register_record(subparsers: argparse._SubParsersAction) -> None:
    """Add ``tse record``."""
    p = subparsers.add_parser(
        'record', help='record topics into a rosbag2 bag until Ctrl-C',
        description='Run the recorder node standalone: every topic of the namespace (plus '
        '/diagnostics, /parameter_events, /rosout) or the given ones, into OUTPUT_DIR/NAME '
        '(MCAP by default). Ctrl-C closes the bag; after a crash use `tse recover`.')
    p.add_argument('topics', nargs='*', help='topic globs (relative ones inside the '
                   "namespace, '!' excludes); default: everything in the namespace")
    p.add_argument('-o', '--output-dir', default='.', help='directory for the bag (default .)')
    p.add_argument('-n', '--name', default='', help='bag directory name (default '
                   'tse_YYYYmmdd_HHMMSS)')
    p.add_argument('--namespace', default='/tse', help='namespace of the graph (default /tse)')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    p.add_argument('--sim-time', action='store_true', help='stamp with sim time (/clock)')
    p.add_argument('--record-clock', action='store_true', help='also record /clock')
    p.add_argument('--flush-period', type=float, default=0.25, metavar='S',
                   help='seconds between flushes to disk, <= 0.5 (default 0.25)')
    p.add_argument('--params-file', type=Path, help='ROS params file for the recorder')
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: environment)')
    p.set_defaults(func=_run_record)


def record_ros_args(args: argparse.Namespace) -> list[str]:
    """The ``--ros-args`` command line that ``tse record`` hands to the recorder node."""
    ns = args.namespace if args.namespace.startswith('/') else '/' + args.namespace
    out = ['tse-record', '--ros-args', '-r', f'__ns:={ns}']
    if args.params_file is not None:
        out += ['--params-file', str(args.params_file)]
    params: dict[str, str] = {
        'output_dir': _quote(str(args.output_dir)), 'storage': _quote(args.storage),
        'flush_period_s': repr(float(args.flush_period)),
        'record_clock': 'true' if args.record_clock else 'false',
        'use_sim_time': 'true' if args.sim_time else 'false'}
    if args.name:
        params['bag_name'] = _quote(args.name)
    if args.topics:
        params['topics'] = '[' + ','.join(_quote(t) for t in args.topics) + ']'
    for key, value in params.items():
        out += ['-p', f'{key}:={value}']
    return out


def _quote(text: str) -> str:
    """A YAML single-quoted scalar (``-p`` values are parsed as YAML: ``*``, ``!``, digits)."""
    return "'" + text.replace("'", "''") + "'"


def _run_record(args: argparse.Namespace) -> int:
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            print(f'tse record: --domain-id {args.domain_id} is not in 0..232', file=sys.stderr)
            return 2
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    from tse_bringup.node_main import run_node
    from tse_bringup.recorder_node import RecorderNode
    return run_node(RecorderNode, record_ros_args(args))


# -- tse export -------------------------------------------------------------------------------

def register_export(subparsers: argparse._SubParsersAction) -> None:
    """Add ``tse export``."""
    p = subparsers.add_parser(
        'export', help='bag -> CSV on a common time base (one column per Float64 topic)',
        description='One row per tick of a RATE Hz time base from the first sample, one '
        'column per Float64 topic holding its latest value at the tick (zero-order hold; NaN '
        'before its first sample), like the 10 Hz spreadsheets of the thesis. Columns: '
        'time_s, stamp_ns, then the topics. Warns (stderr) about a topic whose stamps go '
        'backwards in the bag (two episodes interleaved, e.g. a restarted sim clock).')
    p.add_argument('bag', type=Path, help='bag directory')
    p.add_argument('-o', '--output', default='-', help="CSV file ('-' = stdout, default)")
    p.add_argument('--rate', type=float, default=10.0, help='time base rate in Hz (default 10)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='topics to export (default: every Float64 topic)')
    p.add_argument('--start', type=float, metavar='S', help='start, s after the first sample')
    p.add_argument('--end', type=float, metavar='S', help='end, s after the first sample')
    p.add_argument('--na-rep', default='NaN', help='text for missing values (default NaN)')
    p.set_defaults(func=_run_export)


def _run_export(args: argparse.Namespace) -> int:
    from tse_bringup.bag_export import ExportError, export_csv
    from tse_bringup.bag_reader import BagReadError
    out: Any = sys.stdout if args.output == '-' else Path(args.output)
    try:
        report = export_csv(args.bag, out, rate_hz=args.rate, topics=args.topics,
                            start_s=args.start, end_s=args.end, na_rep=args.na_rep)
    except (ExportError, BagReadError) as exc:
        print(f'tse export: {exc}', file=sys.stderr)
        return 2
    print(report.describe(), file=sys.stderr)
    return 0


# -- tse recover ------------------------------------------------------------------------------

def register_recover(subparsers: argparse._SubParsersAction) -> None:
    """Add ``tse recover``."""
    p = subparsers.add_parser(
        'recover', help='rebuild a bag left incomplete by a crash or kill -9',
        description='Read every intact record of the bag\'s storage file (everything up to '
        'the recorder\'s last flush), write a complete bag with metadata.yaml, verify it '
        'reads back, and swap it in. The original file is kept as <file>.damaged.')
    p.add_argument('bag', type=Path, help='bag directory')
    p.add_argument('--discard-damaged', action='store_true',
                   help='delete the original file once the rebuilt bag verified')
    p.add_argument('--force', action='store_true',
                   help='rebuild even a complete bag or one whose recorder seems alive')
    p.set_defaults(func=_run_recover)


def _run_recover(args: argparse.Namespace) -> int:
    from tse_bringup.bag_recover import BagRecoveryError, bag_status, recover_bag
    try:
        status = bag_status(args.bag)
        if status.state == 'complete' and not args.force:
            print(f'{args.bag} is complete ({status.reason}); nothing to recover')
            return 0
        report = recover_bag(args.bag, keep_damaged=not args.discard_damaged,
                             force=args.force)
    except BagRecoveryError as exc:
        print(f'tse recover: {exc}', file=sys.stderr)
        return 1
    print(report.describe())
    return 0


# -- tse bag-info -----------------------------------------------------------------------------

def register_bag_info(subparsers: argparse._SubParsersAction) -> None:
    """Add ``tse bag-info``."""
    p = subparsers.add_parser(
        'bag-info', help='topics, message counts and duration of a bag',
        description='Summary of a bag. For a bag left by an interrupted recording, shows what '
        'is on disk and exits 1 (run `tse recover`). Warns about topics whose stamps go '
        'backwards in write order (two episodes interleaved, e.g. a restarted sim clock).')
    p.add_argument('bag', type=Path, help='bag directory')
    p.add_argument('--json', action='store_true', help='machine-readable output')
    p.set_defaults(func=_run_bag_info)


def _run_bag_info(args: argparse.Namespace) -> int:
    from tse_bringup.bag_reader import (BagIncompleteError, BagReadError, bag_info,
                                        describe_reversals, stamp_reversals)
    from tse_bringup.bag_recover import BagRecoveryError, bag_status, count_mcap_messages
    try:
        info = bag_info(args.bag)
    except BagIncompleteError as exc:
        try:
            status = bag_status(args.bag)
        except BagRecoveryError as err:
            print(f'tse bag-info: {err}', file=sys.stderr)
            return 2
        counts: dict[str, int] = {}
        if status.storage == 'mcap':
            for f in status.storage_files:
                for topic, n in count_mcap_messages(f).items():
                    counts[topic] = counts.get(topic, 0) + n
        if args.json:
            print(json.dumps({'path': str(args.bag), 'state': 'interrupted',
                              'reason': status.reason, 'on_disk': counts}, indent=1))
        else:
            print(f'{exc}')
            for topic, n in sorted(counts.items()):
                print(f'  on disk: {topic}: {n}')
        return 1
    except BagReadError as exc:
        print(f'tse bag-info: {exc}', file=sys.stderr)
        return 2
    reversals = stamp_reversals(args.bag)
    if args.json:
        print(json.dumps({'path': str(info.path), 'state': 'complete', 'storage': info.storage,
                          'start_ns': info.start_ns, 'end_ns': info.end_ns,
                          'duration_s': info.duration_s, 'message_count': info.message_count,
                          'topics': [{'name': t.name, 'type': t.msgtype, 'count': t.count}
                                     for t in info.topics],
                          'stamps_go_back': {t: {'count': r.count,
                                                 'largest_back_s': r.largest_back_s,
                                                 'first_index': r.first_index}
                                             for t, r in sorted(reversals.items())}},
                         indent=1))
    else:
        print(info.describe())
    for line in describe_reversals(reversals):
        print(line, file=sys.stderr)
    return 0
