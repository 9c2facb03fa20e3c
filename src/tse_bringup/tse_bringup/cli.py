"""``tse``: the umbrella command line of the workspace.

Subcommands are plugins: each package registers ``name = module:register`` in the
``tse.commands`` entry-point group, where ``register(subparsers)`` adds an argparse subparser
whose ``func(args) -> int`` runs it. ``tse --help`` lists what is installed.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points

__all__ = ['build_parser', 'main']


def build_parser() -> argparse.ArgumentParser:
    """The ``tse`` parser with every installed subcommand."""
    parser = argparse.ArgumentParser(
        prog='tse', description='Twin screw extruder APC: bring graphs up, record, export, '
        'run scenarios, identify models.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for ep in sorted(entry_points(group='tse.commands'), key=lambda e: e.name):
        try:
            ep.load()(sub)
        except Exception as exc:  # a broken plugin must not take the others down
            broken = sub.add_parser(ep.name, help=f'(unavailable: {exc})')
            broken.set_defaults(func=lambda _a, e=exc, n=ep.name: _broken(n, e))
    return parser


def _broken(name: str, exc: Exception) -> int:
    print(f'tse {name}: plugin failed to load: {exc}', file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tse``; returns the subcommand's exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.command_line = ['tse', *argv]          # for result pages that name their command
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
