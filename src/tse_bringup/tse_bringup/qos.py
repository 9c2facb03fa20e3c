"""QoS profiles of the workspace, and why.

- Measurements are published RELIABLE with a deep history so the recorder (a reliable reader)
  gets every sample even at 50-100x real time.
- Controllers and filters read measurements BEST_EFFORT with a short queue: they only need the
  latest value, and a reliable reader that falls behind (a slow first QP, a GC pause) would
  make the simulator's writer block and drop samples for every reader, the recorder included.
- Readers that need every sample (the EWMA filter: its recursion is per sample) read RELIABLE
  with a deep queue and cheap callbacks, so they never hold the writer back.
- Commands are RELIABLE, KEEP_LAST 100: every move matters and arrives in order. A reliable
  KEEP_LAST writer overwrites samples a slow reader has not acknowledged yet; after a clock
  stall on a loaded machine a controller publishes its ramped commands in a burst (about 20
  at once at 20x), and with a depth of 10 the recorder once lost one of them.
"""
from __future__ import annotations

from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy

__all__ = ['MEASUREMENT_PUB_QOS', 'MEASUREMENT_SUB_QOS', 'STREAM_SUB_QOS', 'COMMAND_QOS',
           'LATCHED_QOS']

MEASUREMENT_PUB_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=1000,
                                 reliability=QoSReliabilityPolicy.RELIABLE)
MEASUREMENT_SUB_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=10,
                                 reliability=QoSReliabilityPolicy.BEST_EFFORT)
COMMAND_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=100,
                         reliability=QoSReliabilityPolicy.RELIABLE)
STREAM_SUB_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=1000,
                          reliability=QoSReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=100,
                         reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
