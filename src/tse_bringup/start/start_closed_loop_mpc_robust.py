#!/usr/bin/env python3
"""Start script of the closed_loop_mpc_robust graph (tse_bringup/graphs/closed_loop_mpc_robust.yaml); options as `tse up --help`."""
import sys

from tse_bringup.cli_graph import start_graph

if __name__ == '__main__':
    sys.exit(start_graph('closed_loop_mpc_robust'))
