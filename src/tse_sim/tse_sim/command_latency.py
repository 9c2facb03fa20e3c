"""Where a command's time went on its way into the simulated plant: transport and queue.

Each command the simulator takes carries two middleware stamps (rmw message info, wall
time, ns): ``source_timestamp`` (the publisher's write) and ``received_timestamp`` (the
subscriber's middleware stored it). With the time the simulator took it before a plant step,
a late command splits into

- transport: source -> received, the publisher's process, the middleware and the receiving
  process's middleware threads;
- queue: received -> taken, the simulator's own pacing (a stall, or a long catch-up tick).

A command whose sum is worth at least :data:`LATE_SIM_S` of sim time at the current
real-time factor is reported (:class:`CommandLatency.take` returns it). No ROS here.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ['LATE_SIM_S', 'LateCommand', 'CommandLatency']

# Half the run's command-delivery limit (tse_bringup.run_validity.DELIVERY_LIMIT_S, 1 s).
LATE_SIM_S = 0.5


@dataclass(frozen=True)
class LateCommand:
    """One late command: the topic and its transport and queue times (ms of wall time)."""

    topic: str
    transport_ms: float
    queue_ms: float
    sim_late_s: float            # (transport + queue) x real-time factor

    def to_dict(self) -> dict[str, float | str]:
        return {'topic': self.topic, 'transport_ms': round(self.transport_ms, 3),
                'queue_ms': round(self.queue_ms, 3), 'sim_late_s': round(self.sim_late_s, 3)}


class CommandLatency:
    """Largest transport and queue times of the commands taken, and the late ones."""

    def __init__(self) -> None:
        self.taken = 0
        self.late = 0
        self.max_transport_ms = 0.0
        self.max_queue_ms = 0.0

    def take(self, topic: str, source_ns: int | None, received_ns: int | None,
             taken_ns: int, real_time_factor: float) -> LateCommand | None:
        """A command taken at wall time ``taken_ns``; the :class:`LateCommand` if it was late.

        A stamp the middleware did not fill (0 or None) leaves the command out.
        """
        self.taken += 1
        if not source_ns or not received_ns:
            return None
        transport = max(0.0, (received_ns - source_ns) * 1e-6)
        queue = max(0.0, (taken_ns - received_ns) * 1e-6)
        self.max_transport_ms = max(self.max_transport_ms, transport)
        self.max_queue_ms = max(self.max_queue_ms, queue)
        late_s = (transport + queue) * 1e-3 * real_time_factor
        if late_s < LATE_SIM_S:
            return None
        self.late += 1
        return LateCommand(topic, transport, queue, late_s)
