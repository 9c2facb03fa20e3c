"""Scheduling of a node's threads: real-time priority, no start-up garbage scans.

On two cores a controller step or a bridge's round trip shares the processor with the
simulator, the filters, the recorder and whatever else runs. A control thread on a real line
runs at a real-time priority for that reason (ros2_control's controller manager asks for
``SCHED_FIFO`` 50); ``realtime_priority`` asks for it here, for every thread of the node's
process: the executor thread that runs the timers, and the middleware's (Fast DDS) receive
and event threads, which hand every sample to it. With those left at the normal policy the
PLC bridge's sensor -> actuator p99 at load 3 went from 19.29 ms only to 10.23 ms; with every
thread, 6.44-8.47 ms. Threads started later by any of them inherit the policy.

Beside an accelerated simulator it did harm: with the global n-MPC at priority 20 a 20x run
and two 50x runs beside busy loops went invalid (docs/design-notes/
2026-12-24-realtime-priority.md), so the shipped simulated graphs leave it at 0.

A refusal (no ``CAP_SYS_NICE``, no ``rtprio`` limit) is reported and the node runs on at the
normal policy: a node must not refuse to start for want of a priority.

``step_priority`` (the multimodel controllers) is narrower still: ``SCHED_FIFO`` for the
executor thread only while it computes a control step, the normal policy again between steps
(:class:`FifoWhile`). The timers, the middleware and the 500 Hz (wall) of sim-time traffic of
an accelerated run then never run above the simulator; what the priority can take from the
rest is bounded by the steps' own CPU time. At 20x it took the global n-MPC's step p99 from
10-21 ms to 4.6-8.5 ms (wall = CPU time); graph ``closed_loop_nmpc_global`` ships it.

``nice`` is the middle way: the threads stay under the normal policy with a larger share of
the processor (nice -10 weighs about 9x a nice-0 thread in the kernel's fair scheduler), so a
waking control step gets a core sooner, yet an overloaded machine still gives every other
process its share: a niced controller cannot starve the simulator that feeds it, as a
``SCHED_FIFO`` one did.

Plain module (no ROS import).
"""
from __future__ import annotations

import gc
import os
import threading
from dataclasses import dataclass

__all__ = ['MAX_PRIORITY', 'NICE_RANGE', 'FifoWhile', 'SchedulingOutcome',
           'set_thread_priority', 'set_thread_nice', 'process_threads', 'thread_policies',
           'thread_nice_values']

# 99 is left to the kernel's own watchdog threads; a controller below them.
MAX_PRIORITY = 98
#: nice values of Linux, most favoured first
NICE_RANGE = (-20, 19)


@dataclass(frozen=True)
class SchedulingOutcome:
    """What :func:`set_thread_priority` got: the policy in force and why."""

    realtime: bool
    priority: int
    message: str
    refused: bool = False


def process_threads() -> list[int]:
    """Kernel thread ids of every thread of this process (``/proc/self/task``)."""
    try:
        return sorted(int(t) for t in os.listdir('/proc/self/task'))
    except OSError:
        return []


def _thread_stat_fields(pid: int | str):
    """The fields after the name of ``/proc/<pid>/task/<tid>/stat``, for every thread (field
    3 of the file is index 0)."""
    for tid in os.listdir(f'/proc/{pid}/task'):
        with open(f'/proc/{pid}/task/{tid}/stat', encoding='utf-8', errors='replace') as fh:
            yield fh.read().rsplit(')', 1)[1].split()


def thread_policies(pid: int | str = 'self') -> set[tuple[int, int]]:
    """``(policy, rt priority)`` of every thread of process ``pid``, from ``/proc``: policy 0
    is ``SCHED_OTHER``, 1 ``SCHED_FIFO`` (fields 41 and 40 of ``/proc/<pid>/task/<tid>/stat``).
    """
    return {(int(f[38]), int(f[37])) for f in _thread_stat_fields(pid)}


def thread_nice_values(pid: int | str = 'self') -> set[int]:
    """The nice value of every thread of process ``pid`` (field 19 of
    ``/proc/<pid>/task/<tid>/stat``)."""
    return {int(f[16]) for f in _thread_stat_fields(pid)}


def set_thread_nice(nice: int, *, whole_process: bool = True) -> SchedulingOutcome:
    """Give the calling thread (or every thread of the process) the nice value ``nice``.

    On Linux a nice value belongs to a thread (``setpriority(PRIO_PROCESS, tid)``), and
    threads started later inherit it. Below 0 needs ``CAP_SYS_NICE`` or an ``RLIMIT_NICE``
    (``nice`` in limits.conf); a refusal is reported (``refused``) and the threads keep
    their value. 0 leaves them as they are.
    """
    n = int(nice)
    lo, hi = NICE_RANGE
    if not lo <= n <= hi:
        raise ValueError(f'nice: must be in [{lo}, {hi}], got {nice!r}')
    if n == 0:
        return SchedulingOutcome(False, 0, 'nice 0')
    tids = process_threads() if whole_process else [threading.get_native_id()]
    try:
        for tid in tids:
            try:
                os.setpriority(os.PRIO_PROCESS, tid, n)
            except ProcessLookupError:     # a thread that ended meanwhile
                pass
    except PermissionError:
        return SchedulingOutcome(False, 0, f'nice {n} refused (below 0 needs CAP_SYS_NICE or '
                                 "a 'nice' limit for this user): nice 0", refused=True)
    which = f'{len(tids)} threads of the process' if whole_process else 'the calling thread'
    return SchedulingOutcome(False, 0, f'nice {n} for {which}')


def set_thread_priority(priority: int, *, freeze_gc: bool = True,
                        whole_process: bool = False) -> SchedulingOutcome:
    """Put the calling thread under ``SCHED_FIFO`` at ``priority`` (0: leave it as it is).

    Parameters
    ----------
    priority : int
        1..:data:`MAX_PRIORITY` for ``SCHED_FIFO``; 0 keeps the normal policy.
    whole_process : bool
        Every thread of the process (:func:`process_threads`), not only the calling one.
    freeze_gc : bool
        Move every object alive now (modules, models, the node) out of the cyclic garbage
        collector's reach (:func:`gc.freeze`): a full collection then scans only what the
        steps allocate, not the whole start-up heap.

    Returns
    -------
    SchedulingOutcome
        ``refused`` True when the system said no (the thread keeps its policy).
    """
    p = int(priority)
    if not 0 <= p <= MAX_PRIORITY:
        raise ValueError(f'realtime_priority: must be in [0, {MAX_PRIORITY}], got {priority!r}')
    if freeze_gc:
        gc.collect()
        gc.freeze()
    if p == 0:
        return SchedulingOutcome(False, 0, 'normal scheduling (realtime_priority 0)')
    if not hasattr(os, 'sched_setscheduler'):
        return SchedulingOutcome(False, 0, f'SCHED_FIFO {p} not available on this system: '
                                 'normal scheduling', refused=True)
    tids = process_threads() if whole_process else [0]      # 0: the calling thread
    try:
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(p))
            except ProcessLookupError:     # a thread that ended meanwhile
                pass
    except PermissionError:
        return SchedulingOutcome(False, 0, f'SCHED_FIFO {p} refused (needs CAP_SYS_NICE or an '
                                 "'rtprio' limit for this user): normal scheduling",
                                 refused=True)
    except OSError as exc:
        return SchedulingOutcome(False, 0, f'SCHED_FIFO {p} refused ({exc}): normal '
                                 'scheduling', refused=True)
    which = f'{len(tids)} threads of the process' if whole_process else 'the calling thread'
    return SchedulingOutcome(True, p, f'SCHED_FIFO priority {p} for {which}')


class FifoWhile:
    """``SCHED_FIFO`` at ``priority`` for the calling thread inside ``with``, its own policy
    again after (two system calls a use).

    Built once (it tries the priority at once and, refused, stays off with
    :attr:`outcome` saying why); 0 is off. A thread already under a real-time policy is left
    alone.
    """

    def __init__(self, priority: int) -> None:
        p = int(priority)
        if not 0 <= p <= MAX_PRIORITY:
            raise ValueError(f'step_priority: must be in [0, {MAX_PRIORITY}], got {priority!r}')
        self.priority = p
        self.outcome = SchedulingOutcome(False, 0, 'step priority off (step_priority 0)')
        if p and not hasattr(os, 'sched_setscheduler'):
            self.outcome = SchedulingOutcome(False, 0, f'SCHED_FIFO {p} not available on this '
                                             'system: steps at the normal policy', refused=True)
            self.priority = 0
        elif p:
            try:
                with self:
                    pass
            except PermissionError:
                self.priority = 0
                self.outcome = SchedulingOutcome(
                    False, 0, f'SCHED_FIFO {p} for the control steps refused (needs '
                    "CAP_SYS_NICE or an 'rtprio' limit): steps at the normal policy",
                    refused=True)
            else:
                self.outcome = SchedulingOutcome(True, p, f'SCHED_FIFO priority {p} for the '
                                                 'control steps only')
        self._saved: tuple[int, int] | None = None

    def __enter__(self) -> 'FifoWhile':
        self._saved = None
        if self.priority:
            policy = os.sched_getscheduler(0)
            if policy not in (os.SCHED_FIFO, os.SCHED_RR):
                saved = (policy, os.sched_getparam(0).sched_priority)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                self._saved = saved
        return self

    def __exit__(self, *exc) -> None:
        if self._saved is not None:
            policy, prio = self._saved
            os.sched_setscheduler(0, policy, os.sched_param(prio))
            self._saved = None
