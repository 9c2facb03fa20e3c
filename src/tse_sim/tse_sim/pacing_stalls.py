"""Stalls of the simulator's pacing: wall time between two plant steps (the moments it takes
commands) that matters in sim time, with the hypervisor's steal time across each.

The simulator paces the plant on wall time (:mod:`tse_sim.sim_node`). When its process does
not run for a while (another process on the core, or the host running something else on the
virtual CPU), the plant catches up in a burst afterwards and a command published meanwhile
reaches the plant that much later in sim time: at 50x a 20 ms stall is 1 s of sim time, the
run's command-delivery limit (:data:`tse_bringup.run_validity.DELIVERY_LIMIT_S`). Reporting
each stall as it happens lets a run that turns out invalid say where the time went. A stall
is counted between plant steps, not timer ticks: a tick that steps a burst takes commands
before each step (busy, not stalled), while a process stopped in the middle of a burst is
stalled all the same. The longest tick is reported apart (:attr:`StallWatch.longest_tick_ms`).

Steal time is the ``steal`` column of ``/proc/stat`` (the time the hypervisor gave this
machine's virtual CPUs to something else), counted in USER_HZ ticks (10 ms). No ROS here.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ['STALL_SIM_S', 'PacingStall', 'StallWatch', 'read_steal_s']

# Half the command-delivery limit: a stall this long already takes half a run's allowance.
STALL_SIM_S = 0.5
# /proc/stat counts steal in 10 ms ticks; reading it more often than this adds nothing.
STEAL_READ_PERIOD_S = 0.01
_USER_HZ = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100


def read_steal_s() -> float | None:
    """Steal time of all CPUs since boot (s), None where ``/proc/stat`` has none."""
    try:
        with open('/proc/stat') as f:
            fields = f.readline().split()
        return int(fields[8]) / _USER_HZ
    except (OSError, IndexError, ValueError):
        return None


@dataclass(frozen=True)
class PacingStall:
    """One stall: the wall gap between two plant steps, its cost in sim time, the steal in it."""

    wall_gap_ms: float           # from the previous plant step to this one
    sim_behind_s: float          # (gap - tick period) x real-time factor
    steal_ms: float | None       # steal counted between the readings around the gap

    def to_dict(self) -> dict[str, float | None]:
        return {'wall_gap_ms': round(self.wall_gap_ms, 3),
                'sim_behind_s': round(self.sim_behind_s, 3),
                'steal_ms': None if self.steal_ms is None else round(self.steal_ms, 1)}


class StallWatch:
    """Watches the gaps between plant steps for stalls of at least ``STALL_SIM_S`` of sim time.

    Call :meth:`step` before every plant step, :meth:`tick_started` and :meth:`tick_done`
    around every timer tick.

    Parameters
    ----------
    read_steal : callable
        Steal time so far (s) or None; :func:`read_steal_s` by default.
    """

    def __init__(self, read_steal: Callable[[], float | None] = read_steal_s) -> None:
        self._read_steal = read_steal
        self._last_step: float | None = None
        self._tick_start: float | None = None
        self._steal_at: tuple[float, float | None] | None = None
        self.stalls = 0
        self.largest_gap_ms = 0.0
        self.longest_tick_ms = 0.0
        self._steal_start = read_steal()

    def reset(self) -> None:
        """Forget the last step and tick (after a pause or a change of the timer)."""
        self._last_step = self._tick_start = None

    def steal_since_start_s(self) -> float | None:
        """Steal time counted since this watch was made (s), None where none is counted."""
        now = self._read_steal()
        return None if now is None or self._steal_start is None else now - self._steal_start

    def step(self, now_s: float, real_time_factor: float, period_s: float
             ) -> PacingStall | None:
        """A plant step starts at wall time ``now_s``; the stall that ended with it, if any."""
        last, self._last_step = self._last_step, now_s
        if self._steal_at is None or now_s - self._steal_at[0] >= STEAL_READ_PERIOD_S:
            before = self._steal_at
            self._steal_at = (now_s, self._read_steal())
        else:
            before = None
        if last is None:
            return None
        gap = now_s - last
        self.largest_gap_ms = max(self.largest_gap_ms, 1e3 * gap)
        behind = (gap - period_s) * real_time_factor
        if behind < STALL_SIM_S:
            return None
        self.stalls += 1
        steal = None
        if before is not None and before[1] is not None and self._steal_at[1] is not None:
            steal = 1e3 * (self._steal_at[1] - before[1])
        return PacingStall(1e3 * gap, behind, steal)

    def tick_started(self, now_s: float) -> None:
        """A timer tick starts at wall time ``now_s``."""
        self._tick_start = now_s

    def tick_done(self, now_s: float) -> None:
        """The tick of the last :meth:`tick_started` ended at wall time ``now_s``."""
        if self._tick_start is not None:
            self.longest_tick_ms = max(self.longest_tick_ms, 1e3 * (now_s - self._tick_start))
