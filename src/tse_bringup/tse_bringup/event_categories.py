"""Categories of the records on a line's ``events`` topic (JSON ``std_msgs/String``).

A record is ``{"time_s", "kind", "detail"}`` (the plant's run-time events, the lab, operator
actions), optionally with ``"category"``. :data:`TIMING` marks the simulator's reports on its
own pacing and command delivery (kinds ``pacing_stall`` and ``late_command``): under overload
thousands an hour, which the run checks read from the bag and an operator station counts per
kind instead of listing them among the events an operator acts on.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ['TIMING', 'is_timing']

TIMING = 'timing'


def is_timing(record: Mapping[str, Any]) -> bool:
    """Whether an ``events`` record is one of the simulator's timing reports."""
    return record.get('category') == TIMING
