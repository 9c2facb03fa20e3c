"""The read-back rule of one set-point (pure: take-over, foreign values, episodes, local)."""
from __future__ import annotations

import numpy as np
import pytest

from tse_drivers.command_guard import GuardSettings
from tse_drivers.setpoint_channel import SetpointChannel

FEED = GuardSettings(low=1.0, high=12.0, rate_limit_per_s=0.5, watchdog_timeout_s=3.0,
                     on_timeout='hold', safe_value=6.0, max_step_dt_s=0.2)
DT = 0.1


class Device:
    """A set-point register the channel writes and someone else may write too."""

    def __init__(self, value: float) -> None:
        self.value = value
        self.logs: list[tuple[str, str]] = []
        self.t = 0.0

    def cycle(self, ch: SetpointChannel, command: float | None = None) -> float | None:
        """One poll: read -> observe -> (command) -> step -> write."""
        self.t += DT
        self.logs += ch.observe(self.value, self.t)
        if command is not None:
            ch.guard.command(command, self.t)
        y = ch.next_output(self.t, 1.0)
        if y is not None:
            self.value = y
            self.logs += ch.written(y, self.t)
        return y


def channel(remote: bool = True) -> SetpointChannel:
    return SetpointChannel('feeder/feed_rate/command', FEED, 1e-3, 'kg/h', 'register 0',
                           remote=remote, setpoint_topic='feeder/feed_rate/setpoint')


def errors(dev: Device) -> list[str]:
    return [m for lvl, m in dev.logs if lvl == 'error']


def test_take_over_is_bumpless_and_logged_once():
    ch, dev = channel(), Device(6.0)
    for _ in range(5):
        dev.cycle(ch, 6.0)
    assert dev.value == 6.0 and ch.last_written == 6.0 and ch.episode is None
    assert [m for _, m in dev.logs] == [
        'feeder/feed_rate/command: synchronised to 6 kg/h from register 0']


def test_out_of_bounds_foreign_value_is_clamped_at_once_ramped_back_and_one_episode():
    ch, dev = channel(), Device(10.0)
    for _ in range(3):
        dev.cycle(ch, 10.0)
    dev.value = 25.0                                       # an HMI writes 25 kg/h
    trace = []
    for _ in range(60):
        dev.cycle(ch, 10.0)
        trace.append(dev.value)
    assert trace[0] == 12.0, 'the high bound at once'
    assert np.diff(trace).max() <= 0.0 and np.abs(np.diff(trace)).max() <= 0.5 * DT + 1e-9
    assert dev.value == 10.0 and ch.episode is None
    assert ch.counters == {'foreign_values': 1, 'foreign_episodes': 1, 'clamped_takeovers': 0}
    (err,) = errors(dev)
    assert 'holds 25 kg/h, not the 10 kg/h' in err and '12 written at once' in err
    assert 'follows the bridge again at 10 kg/h' in dev.logs[-1][1]
    assert ch.last_episode[0] == 25.0 and ch.last_episode[1] == pytest.approx(4.0, abs=0.25)


def test_repeated_foreign_writes_are_counted_but_logged_once_per_episode():
    ch, dev = channel(), Device(6.0)
    dev.cycle(ch, 6.0)
    dev.cycle(ch, 6.0)
    for v in (8.0, 8.5, 9.0):                              # a second master keeps writing
        dev.value = v
        dev.cycle(ch, 6.0)
        assert ch.mismatch and ch.episode is not None and ch.snapshot(dev.t)['foreign_value'] == v
    while ch.episode is not None:
        dev.cycle(ch, 6.0)
    assert ch.counters['foreign_values'] == 3 and ch.counters['foreign_episodes'] == 1
    assert len(errors(dev)) == 1
    dev.value = 7.0                                        # a new episode later
    dev.cycle(ch, 6.0)
    assert ch.counters['foreign_episodes'] == 2 and len(errors(dev)) == 2


def test_below_the_bounds_at_a_take_over_waits_but_below_after_control_is_restored():
    ch, dev = channel(), Device(0.0)                       # feeder stopped at start-up
    for _ in range(5):
        assert dev.cycle(ch, 6.0) is None
    assert dev.value == 0.0 and ch.guard.state.value == 'out_of_bounds'
    assert len(errors(dev)) == 1 and 'not taken over' in errors(dev)[0]
    dev.value = 2.0                                        # the operator started it
    dev.cycle(ch, 6.0)
    assert 'inside the bounds again' in dev.logs[-1][1]
    while dev.value < 6.0:
        dev.cycle(ch, 6.0)
    dev.value = 0.2                                        # now a foreign write below
    assert dev.cycle(ch, 6.0) == 1.0, 'the low bound at once'
    assert ch.episode is not None


def test_above_the_bounds_at_a_take_over_is_clamped_with_an_episode():
    ch, dev = channel(), Device(25.0)
    assert dev.cycle(ch, 10.0) == 12.0
    assert ch.counters['clamped_takeovers'] == 1 and ch.episode is not None
    while ch.episode is not None:
        dev.cycle(ch, 10.0)
    assert dev.value == 10.0


def test_local_mode_owns_nothing_and_closes_an_episode():
    ch, dev = channel(), Device(6.0)
    dev.cycle(ch, 6.0)
    dev.cycle(ch, 6.0)
    dev.value = 9.0
    dev.cycle(ch, 6.0)
    assert ch.episode is not None
    ch.guard.set_remote(False, dev.t)
    dev.value = 30.0                                       # the operator, in local mode
    for _ in range(3):
        assert dev.cycle(ch) is None
    assert dev.value == 30.0 and ch.episode is None and 'local' in dev.logs[-1][1]
    assert ch.counters['foreign_values'] == 1


def test_one_way_episode_ends_with_the_write():
    ch = SetpointChannel('drive/screw_speed/command', GuardSettings(100.0, 200.0, 10.0),
                         1e-3, 'rpm', 'tag', two_way=False)
    logs = ch.take_over(205.0, 0.0, 'measured tag')
    assert 'above the bound 200' in logs[0][1] and ch.episode is not None
    y = ch.next_output(0.0, 1.0)
    assert y == 200.0
    assert 'not read back' in ch.written(y, 0.0)[0][1] and ch.episode is None
