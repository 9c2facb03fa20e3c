"""Real-time scheduling of a control thread (tse_bringup.realtime), on threads of this process
so that the test runner keeps its own policy."""
from __future__ import annotations

import gc
import os
import threading

import pytest

from tse_bringup.realtime import MAX_PRIORITY, set_thread_priority


def _in_thread(fn):
    out = {}

    def run():
        out['outcome'] = fn()
        out['policy'] = os.sched_getscheduler(0)
        out['priority'] = os.sched_getparam(0).sched_priority
    t = threading.Thread(target=run)
    t.start()
    t.join(10.0)
    return out


def _can_fifo() -> bool:
    got = _in_thread(lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1)))
    return got.get('policy') == os.SCHED_FIFO


def test_zero_leaves_the_thread_at_the_normal_policy():
    got = _in_thread(lambda: set_thread_priority(0, freeze_gc=False))
    assert got['policy'] == os.SCHED_OTHER
    assert not got['outcome'].realtime and not got['outcome'].refused


@pytest.mark.skipif(not _can_fifo(), reason='this machine grants no SCHED_FIFO')
def test_a_priority_puts_only_the_calling_thread_under_sched_fifo():
    got = _in_thread(lambda: set_thread_priority(20, freeze_gc=False))
    assert got['outcome'].realtime and got['outcome'].priority == 20
    assert (got['policy'], got['priority']) == (os.SCHED_FIFO, 20)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER          # this thread untouched


def test_a_refusal_is_reported_and_the_thread_runs_on(monkeypatch):
    # a mock for what this machine (root, CAP_SYS_NICE) cannot show: a user without the right
    def refuse(*_):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    out = set_thread_priority(50, freeze_gc=False)
    assert out.refused and not out.realtime
    assert 'CAP_SYS_NICE' in out.message and 'normal scheduling' in out.message


@pytest.mark.parametrize('bad', [-1, MAX_PRIORITY + 1])
def test_a_priority_outside_the_range_is_refused_with_the_range(bad):
    with pytest.raises(ValueError, match=r'\[0, 98\]'):
        set_thread_priority(bad, freeze_gc=False)


def test_start_up_objects_are_frozen_out_of_the_collector():
    gc.unfreeze()
    try:
        set_thread_priority(0)
        assert gc.get_freeze_count() > 1000
    finally:
        gc.unfreeze()


@pytest.mark.skipif(not _can_fifo(), reason='this machine grants no SCHED_FIFO')
def test_whole_process_reaches_threads_started_before_and_after():
    import subprocess
    import sys
    code = (
        'import os, threading, time\n'
        'from tse_bringup.realtime import set_thread_priority\n'
        'ev = threading.Event()\n'
        'before = threading.Thread(target=ev.wait); before.start()\n'
        'out = set_thread_priority(7, freeze_gc=False, whole_process=True)\n'
        'after = threading.Thread(target=ev.wait); after.start()\n'
        'from tse_bringup.realtime import thread_policies\n'
        'pol, n = thread_policies(), len(os.listdir("/proc/self/task"))\n'
        'ev.set(); print(n, sorted(pol), out.message)\n')   # counted while all three live
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    n, _, rest = res.stdout.partition(' ')
    assert int(n) >= 3 and rest.startswith('[(1, 7)]'), res.stdout     # all SCHED_FIFO 7
    assert 'threads of the process' in rest


def _nice_in_child(nice: int) -> list[str]:
    """``set_thread_nice(nice)`` for the whole process of a child interpreter, with a thread
    started before and one after; what it printed: thread count, nice values, message."""
    import subprocess
    import sys
    code = (
        'import os, sys, threading\n'
        'from tse_bringup.realtime import set_thread_nice, thread_nice_values\n'
        'ev = threading.Event()\n'
        'before = threading.Thread(target=ev.wait); before.start()\n'
        f'out = set_thread_nice({nice})\n'
        'after = threading.Thread(target=ev.wait); after.start()\n'
        'vals, n = thread_nice_values(), len(os.listdir("/proc/self/task"))\n'
        'ev.set(); print(n, sorted(vals), out.refused, out.message, sep="|")\n')
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    return res.stdout.strip().split('|')


def test_nice_reaches_every_thread_started_before_and_after():
    # raising the nice value is allowed to anyone: this runs on any machine
    n, vals, refused, message = _nice_in_child(7)
    assert int(n) >= 3 and vals == '[7]' and refused == 'False', (n, vals, message)
    assert 'nice 7 for' in message and 'threads of the process' in message


def test_a_negative_nice_is_granted_or_refused_with_the_reason():
    n, vals, refused, message = _nice_in_child(-5)
    if refused == 'True':          # no CAP_SYS_NICE: the threads keep nice 0
        assert vals == '[0]' and 'CAP_SYS_NICE' in message, message
    else:
        assert vals == '[-5]', (vals, message)


def test_a_nice_refusal_is_reported_and_the_thread_runs_on(monkeypatch):
    # a mock for what this machine (root) cannot show: a user without the right
    from tse_bringup.realtime import set_thread_nice

    def refuse(*_):
        raise PermissionError(13, 'Permission denied')
    monkeypatch.setattr(os, 'setpriority', refuse)
    out = set_thread_nice(-10)
    assert out.refused and 'CAP_SYS_NICE' in out.message and out.message.endswith('nice 0')


@pytest.mark.parametrize('bad', [-21, 20])
def test_a_nice_outside_the_range_is_refused_with_the_range(bad):
    from tse_bringup.realtime import set_thread_nice
    with pytest.raises(ValueError, match=r'\[-20, 19\]'):
        set_thread_nice(bad)


@pytest.mark.skipif(not _can_fifo(), reason='this machine grants no SCHED_FIFO')
def test_fifo_while_holds_the_priority_only_inside_the_block():
    from tse_bringup.realtime import FifoWhile

    def run():
        fifo = FifoWhile(15)
        inside = []
        for _ in range(3):                        # one object, used at every step
            with fifo:
                inside.append((os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))
        return fifo.outcome, inside, os.sched_getscheduler(0)
    got = _in_thread(run)
    outcome, inside, after = got['outcome']
    assert outcome.realtime and 'control steps only' in outcome.message
    assert inside == [(os.SCHED_FIFO, 15)] * 3
    assert after == os.SCHED_OTHER and got['policy'] == os.SCHED_OTHER


@pytest.mark.skipif(not _can_fifo(), reason='this machine grants no SCHED_FIFO')
def test_fifo_while_leaves_a_real_time_thread_as_it_is():
    from tse_bringup.realtime import FifoWhile

    def run():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(30))
        with FifoWhile(15):
            inside = os.sched_getparam(0).sched_priority
        return inside, os.sched_getparam(0).sched_priority
    assert _in_thread(run)['outcome'] == (30, 30)


def test_fifo_while_refused_is_off_and_says_why(monkeypatch):
    # a mock for what this machine (root) cannot show: a user without the right
    from tse_bringup.realtime import FifoWhile

    def refuse(*_):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(os, 'sched_setscheduler', refuse)
    fifo = FifoWhile(20)
    assert fifo.outcome.refused and fifo.priority == 0 and 'CAP_SYS_NICE' in fifo.outcome.message
    with fifo:                                    # a no-op now, never raises
        pass


def test_fifo_while_zero_is_off_and_a_bad_priority_is_refused():
    from tse_bringup.realtime import FifoWhile
    off = FifoWhile(0)
    assert not off.outcome.realtime and not off.outcome.refused
    with pytest.raises(ValueError, match=r'step_priority: must be in \[0, 98\]'):
        FifoWhile(99)
