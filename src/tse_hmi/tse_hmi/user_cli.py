"""``tse-hmi-user add|remove|list --users-file PATH``: manage the operator station's users.

``--users-file`` may stand before or after the subcommand (``tse hmi-user add anna --role
operator --users-file F`` and ``tse hmi-user --users-file F add anna --role operator``).
"""
from __future__ import annotations

import argparse
import getpass
import os
import sys

from tse_hmi.auth import ROLES, AuthError, UserStore

__all__ = ['main', 'fill', 'run']


DESCRIPTION = ('Manage the users of the tse operator station (passwords stored as salted '
               'scrypt hashes; roles viewer, operator, engineer).')


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='tse-hmi-user', description=DESCRIPTION)
    fill(ap)
    return ap


def fill(ap: argparse.ArgumentParser) -> None:
    """Add the options and subcommands (also used by ``tse hmi-user``)."""
    users = argparse.ArgumentParser(add_help=False)
    # SUPPRESS: a subcommand's own default must not overwrite a value given before it
    users.add_argument('--users-file', default=argparse.SUPPRESS,
                       help='users file (JSON, created 0600); required')
    ap.add_argument('--users-file', default=argparse.SUPPRESS,
                    help='users file (JSON, created 0600); required, here or after the '
                    'subcommand')
    sub = ap.add_subparsers(dest='cmd', required=True)
    add = sub.add_parser('add', help='add (or with --replace change) a user', parents=[users])
    add.add_argument('name')
    add.add_argument('--role', choices=ROLES, required=True)
    add.add_argument('--password-stdin', action='store_true',
                     help='read the password from the first line of stdin (for scripts)')
    add.add_argument('--replace', action='store_true', help='change an existing user')
    rm = sub.add_parser('remove', help='remove a user', parents=[users])
    rm.add_argument('name')
    sub.add_parser('list', help='list users and roles', parents=[users])
    ap.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    return run(_parser().parse_args(argv))


def run(args: argparse.Namespace) -> int:
    if not getattr(args, 'users_file', None):
        print('tse-hmi-user: --users-file is required', file=sys.stderr)
        return 2
    try:
        store = UserStore(args.users_file)
        if args.cmd == 'add':
            if args.password_stdin:
                password = sys.stdin.readline().rstrip('\n')
            else:
                password = getpass.getpass(f'password for {args.name}: ')
                if getpass.getpass('again: ') != password:
                    print('passwords differ', file=sys.stderr)
                    return 1
            store.add(args.name, password, args.role, replace=args.replace)
            print(f'{args.name}: {args.role} ({os.path.abspath(args.users_file)})')
        elif args.cmd == 'remove':
            store.remove(args.name)
            print(f'{args.name} removed (sessions end at the station\'s next restart)')
        else:
            for name, role in store.listing():
                print(f'{name}\t{role}')
    except AuthError as exc:
        print(f'tse-hmi-user: {exc}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
