"""Lost messages counted per publisher: a second publisher on a topic is not a loss.

rclpy Jazzy's message info carries no publisher GID, so :class:`SequenceTracker` tells the
publishers apart by their own increasing sequence numbers.
"""
from __future__ import annotations

import struct

import pytest

from tse_bringup.bag_writer import BagRecorder, BagWriter, SequenceTracker

F64 = 'std_msgs/msg/Float64'


def lost(seqs, **kw) -> tuple[int, int]:
    t = SequenceTracker(**kw)
    for s in seqs:
        t.observe(s)
    return t.lost, t.runs


def test_one_publisher_counts_every_jump():
    assert lost([1, 2, 5, 6, 9]) == (4, 1)
    # restarted: its 1, 2, 3 open a new run (no loss); 4 continues either run, 6 loses 5
    assert lost([1, 2, 3, 1, 2, 3, 4, 6]) == (1, 2)


def test_a_second_publisher_starting_low_is_no_loss():
    sim = list(range(8000, 9000))
    seq = []
    for i, s in enumerate(sim):
        seq.append(s)
        if i % 25 == 0:
            seq.append(i // 25 + 1)                      # an operator's 1, 2, 3, ...
    assert lost(seq) == (0, 2)


def test_a_second_publisher_starting_high_is_taken_back():
    a, b = list(range(1, 2001)), list(range(5000, 5100))
    seq = []
    for i, s in enumerate(a):
        seq.append(s)
        if i % 20 == 0 and i // 20 < len(b):
            seq.append(b[i // 20])
    assert lost(seq) == (0, 2)


def test_real_loss_is_still_counted_beside_a_second_publisher():
    a = [s for s in range(1, 3001) if s % 100]   # every 100th lost; 3000 is never followed
    seq = []
    for i, s in enumerate(a):
        seq.append(s)
        if i % 100 == 50:
            seq.append(i // 100 + 1)
    assert lost(seq) == (29, 2)


def test_runs_are_bounded():
    t = SequenceTracker(max_runs=2)
    for s in (5, 4, 3, 2, 1):                 # five publishers (or restarts), none continued
        t.observe(s)
    assert t.runs == 2 and t.lost == 0
    t.observe(3)                              # continues the kept run at 2 (1 and 2 kept)
    assert t.lost == 0 and t.runs == 2
    with pytest.raises(ValueError, match='max_runs'):
        SequenceTracker(max_runs=0)


def test_recorder_two_publishers_on_one_topic_lose_nothing(tmp_path):
    # the false alarm: the publisher count was one when the second publisher started
    w = BagWriter(tmp_path / 'b', fsync=False).open()
    rec = BagRecorder(w)
    h = rec.add_topic('/tse/drive/screw_speed/command', F64, publishers=1)
    data = b'\x00\x01\x00\x00' + struct.pack('<d', 1.0)
    stamp = 1
    for k in range(1, 5001):
        rec.record(h, data, stamp, 70_000 + k)
        stamp += 1
        if k % 100 == 0:
            rec.record(h, data, stamp, k // 100)
            stamp += 1
    st = rec.stats()
    assert st.lost == 0 and st.per_topic['/tse/drive/screw_speed/command'].messages == 5050
    rec.record(h, data, stamp, 75_003)                  # two of the first publisher's lost
    assert rec.stats().lost == 2
    rec.close()
