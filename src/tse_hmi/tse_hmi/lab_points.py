"""Lab melt-index results placed at their sample time on the trend's time axis (no ROS).

A lab result (:class:`tse_bringup.lab_result.LabResult`, ``quality/lab/result``) is stamped
with its sample window in the *line's* ROS time: sim time when the line runs on a simulator's
``/clock`` (or ``<namespace>/clock``), else the line's system time. It arrives long after the
sample (20 min in the simulated lab), so the MI trend plots it at the window's middle, never
at its arrival.

The trend's frame times ``t`` are the *station's* ROS time (``hmi_node``: ``ros_s()`` at each
update tick): sim time of ``/clock`` when the station runs with ``use_sim_time`` (``tse hmi
--sim-time``), else its system time (Unix epoch seconds). Three cases:

- station on sim time, line on that clock: the two times are the same clock, the sample's
  middle is the frame time as it is (:meth:`ClockMap.identity`);
- station on system time, line on system time (a real plant without a simulator): likewise;
- station on system time, line on a simulator's clock: sim seconds do not run at the rate of
  wall seconds (10x or 20x real time, pauses), so no offset converts them. The station
  records, at every tick, the line's latest clock value next to the frame time
  (:meth:`ClockMap.record`) and reads a sample time off those pairs by linear interpolation
  (:meth:`ClockMap.to_frame`). A sample time outside the recorded pairs (before the station
  started, or older than its trend buffer) cannot be placed honestly and is reported as
  such (None), not guessed.

:class:`LabPoints` keeps the placed results, bounded in number, for the live push and
``/api/history``.
"""
from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from tse_bringup.lab_result import LabResult

__all__ = ['ClockMap', 'LabPoint', 'LabPoints', 'MAX_LAB_POINTS']

#: Lab points kept per line: 500 containers are 10 days at one per 30 min, more than any
#: trend buffer (at most 4 h) shows.
MAX_LAB_POINTS = 500


class ClockMap:
    """Pairs (line clock s, frame time s) recorded at the update ticks; bounded, thread-safe.

    Parameters
    ----------
    capacity : int
        Pairs kept (the trend buffer's rows: a sample older than the buffer is not shown
        anyway), >= 2.
    identity : bool
        True when the line's time and the frame time are one clock (see the module): then
        :meth:`to_frame` returns its argument and nothing needs recording.
    """

    def __init__(self, capacity: int, identity: bool = False) -> None:
        if capacity < 2:
            raise ValueError('capacity must be at least 2')
        self.identity = bool(identity)
        self._pairs: deque[tuple[float, float]] = deque(maxlen=int(capacity))
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._pairs)

    def record(self, line_s: float, frame_s: float) -> None:
        """Record the line's clock ``line_s`` (s) as read at frame time ``frame_s`` (s).

        Both must increase; a line clock that goes back (a simulator restarted, a bag replayed
        from its start) starts the map anew, a repeated or non-finite pair is ignored.
        """
        if not (math.isfinite(line_s) and math.isfinite(frame_s)):
            return
        with self._lock:
            if self._pairs:
                last_line, last_frame = self._pairs[-1]
                if line_s < last_line:
                    self._pairs.clear()
                elif frame_s <= last_frame or line_s == last_line:
                    return
            self._pairs.append((float(line_s), float(frame_s)))

    def to_frame(self, line_s: float) -> float | None:
        """Frame time (s) at which the line's clock read ``line_s`` (s), or None when it lies
        outside the recorded pairs (not known: not guessed)."""
        if not math.isfinite(line_s):
            return None
        if self.identity:
            return float(line_s)
        with self._lock:
            pairs = list(self._pairs)
        if not pairs or not pairs[0][0] <= line_s <= pairs[-1][0]:
            return None
        keys = [p[0] for p in pairs]
        i = bisect.bisect_left(keys, line_s)
        if keys[i] == line_s:
            return pairs[i][1]
        (a0, f0), (a1, f1) = pairs[i - 1], pairs[i]
        return f0 + (f1 - f0) * (line_s - a0) / (a1 - a0)


@dataclass(frozen=True)
class LabPoint:
    """One lab result on the trend.

    Attributes
    ----------
    t : float
        Frame time of the sample window's middle, s (the trend's x axis).
    melt_index : float
        Lab melt index, g/10 min (NaN: not measured).
    viscosity : float
        Lab viscosity at 48 s^-1, Pa*s (NaN: not measured).
    sample_start_s, sample_end_s : float
        The sample window in the line's time, s (as the lab stamped it).
    """

    t: float
    melt_index: float
    viscosity: float
    sample_start_s: float
    sample_end_s: float

    def to_dict(self) -> dict[str, float | None]:
        """JSON-ready fields (NaN as None)."""
        def fin(x: float) -> float | None:
            return x if math.isfinite(x) else None
        return {'t': self.t, 'mi': fin(self.melt_index), 'viscosity': fin(self.viscosity),
                'sample_start_s': self.sample_start_s, 'sample_end_s': self.sample_end_s}


class LabPoints:
    """The lab results of a line placed on the frame time axis; bounded, thread-safe.

    Parameters
    ----------
    clock : ClockMap
        How the line's time maps onto the frame time.
    maxlen : int
        Points kept (the oldest are dropped), >= 1.
    """

    def __init__(self, clock: ClockMap, maxlen: int = MAX_LAB_POINTS) -> None:
        if maxlen < 1:
            raise ValueError('maxlen must be at least 1')
        self.clock = clock
        self._points: deque[LabPoint] = deque(maxlen=int(maxlen))
        self._lock = threading.Lock()
        self.unplaced = 0          # results whose sample time lay outside the clock map
        self.rejected = 0          # malformed messages
        self.last_problem = ''

    def __len__(self) -> int:
        return len(self._points)

    def add_message(self, data: Sequence[float]) -> LabPoint | None:
        """Decode a ``quality/lab/result`` message's ``data`` and place it.

        Returns the new point, or None when the message is malformed, its sample time cannot
        be placed (see :class:`ClockMap`) or the same window is already there (a latched
        result delivered again); ``last_problem`` says why for the first two.
        """
        try:
            result = LabResult.from_array(data)
        except (ValueError, TypeError) as exc:
            self.rejected += 1
            self.last_problem = str(exc)
            return None
        t = self.clock.to_frame(result.sample_mid_s)
        if t is None:
            self.unplaced += 1
            self.last_problem = (f'lab result of sample [{result.sample_start_s:g}, '
                                 f'{result.sample_end_s:g}] s lies outside the recorded '
                                 'clock: not placed on the trend')
            return None
        point = LabPoint(t, result.melt_index_g_10min, result.viscosity_pa_s,
                         result.sample_start_s, result.sample_end_s)
        with self._lock:
            if any(p.sample_start_s == point.sample_start_s and
                   p.sample_end_s == point.sample_end_s for p in self._points):
                return None
            self._points.append(point)
            # results may arrive out of sample order (an on-demand container measured
            # first): keep the list in time order, as the chart wants it
            if len(self._points) > 1 and self._points[-2].t > point.t:
                ordered = sorted(self._points, key=lambda p: p.t)
                self._points.clear()
                self._points.extend(ordered)
        return point

    def window(self, t0: float = -math.inf, t1: float = math.inf,
               newest: int | None = None) -> list[dict]:
        """Points with ``t0 <= t <= t1`` (frame time s), in time order, as dicts; only the
        ``newest`` ones of those when given."""
        with self._lock:
            pts = [p for p in self._points if t0 <= p.t <= t1]
        if newest is not None:
            pts = pts[-newest:] if newest > 0 else []
        return [p.to_dict() for p in pts]
