"""``tse hmi`` (start the operator station) and ``tse hmi-user`` (manage its users).

Registered in the ``tse.commands`` entry-point group, so the ``tse`` command shows them without
a change in tse_bringup. ``tse hmi`` runs the node ``hmi`` in this process (loopback DDS
profile, like every node) for every line it finds.
"""
from __future__ import annotations

import argparse

from tse_hmi import user_cli

__all__ = ['register_hmi', 'register_hmi_user', 'ros_args']


def ros_args(args: argparse.Namespace) -> list[str]:
    """The ``--ros-args`` of the node for the parsed ``tse hmi`` options."""
    out = ['--ros-args', '-r', '__node:=hmi', '-p', f'users_file:={args.users_file}',
           '-p', f'host:={args.host}', '-p', f'port:={args.port}']
    for key in ('tls_cert', 'tls_key', 'audit_file', 'port_file'):
        value = getattr(args, key)
        if value:
            out += ['-p', f'{key}:={value}']
    if args.line:
        out += ['-p', 'lines:=[' + ','.join(args.line) + ']']
    if args.origin:
        out += ['-p', 'allowed_origins:=[' + ','.join(args.origin) + ']']
    if args.sim_time:
        out += ['-p', 'use_sim_time:=true']
    return out


def _run_hmi(args: argparse.Namespace) -> int:
    from tse_bringup.node_main import run_node
    from tse_hmi.hmi_node import HmiNode
    return run_node(HmiNode, ['tse-hmi', *ros_args(args)])


def register_hmi(subparsers) -> None:
    p = subparsers.add_parser(
        'hmi', help='start the operator station (web HMI) for every line found',
        description='Serve the operator station on http(s)://HOST:PORT/ for every line '
        '(namespace) on this ROS domain. Needs a users file (tse hmi-user add ...).')
    p.add_argument('--users-file', required=True, help='made with `tse hmi-user add`')
    p.add_argument('--host', default='127.0.0.1',
                   help='listening address (default 127.0.0.1; another needs TLS)')
    p.add_argument('--port', type=int, default=8080, help='TCP port (default 8080; 0 = any)')
    p.add_argument('--port-file', dest='port_file', help='write the bound port here')
    p.add_argument('--tls-cert', dest='tls_cert', help='PEM certificate (chain)')
    p.add_argument('--tls-key', dest='tls_key', help='PEM private key')
    p.add_argument('--audit-file', dest='audit_file',
                   help='audit log (default $XDG_STATE_HOME/tse_hmi/audit.jsonl)')
    p.add_argument('--line', action='append', default=[], metavar='NAMESPACE',
                   help='serve only these lines (repeatable; default: discover)')
    p.add_argument('--origin', action='append', default=[],
                   help='extra allowed Origin, e.g. behind a reverse proxy (repeatable)')
    p.add_argument('--sim-time', action=argparse.BooleanOptionalAction, default=False,
                   help='trend time axis in sim time (/clock), as the graph runs it')
    p.set_defaults(func=_run_hmi)


def register_hmi_user(subparsers) -> None:
    p = subparsers.add_parser('hmi-user', help="manage the operator station's users",
                              description=user_cli.DESCRIPTION)
    user_cli.fill(p)
