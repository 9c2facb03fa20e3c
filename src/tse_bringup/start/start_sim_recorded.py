#!/usr/bin/env python3
"""Start script of the sim_recorded graph (tse_bringup/graphs/sim_recorded.yaml); options as `tse up --help`."""
import sys

from tse_bringup.cli_graph import start_graph

if __name__ == '__main__':
    sys.exit(start_graph('sim_recorded'))
