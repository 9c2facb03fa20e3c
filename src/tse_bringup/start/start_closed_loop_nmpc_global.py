#!/usr/bin/env python3
"""Start script of the closed_loop_nmpc_global graph (tse_bringup/graphs/closed_loop_nmpc_global.yaml); options as `tse up --help`."""
import sys

from tse_bringup.cli_graph import start_graph

if __name__ == '__main__':
    sys.exit(start_graph('closed_loop_nmpc_global'))
