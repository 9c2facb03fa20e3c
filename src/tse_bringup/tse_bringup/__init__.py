"""Plumbing shared by every node of the twin screw extruder graph.

Loopback Fast DDS profile, parameter and diagnostics helpers, start scripts (graph
launcher), the rosbag2 recorder and the ``tse`` command line.
"""
