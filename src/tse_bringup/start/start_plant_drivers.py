#!/usr/bin/env python3
"""Start script of the plant_drivers graph (tse_bringup/graphs/plant_drivers.yaml); options as `tse up --help`."""
import sys

from tse_bringup.cli_graph import start_graph

if __name__ == '__main__':
    sys.exit(start_graph('plant_drivers'))
