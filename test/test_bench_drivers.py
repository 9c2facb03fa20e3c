"""bench/bench_drivers.py's sensor -> actuator helpers: the command wave and write matching.

Pure computation (no bridge, no device): the commands the bench's controller sends must pass
the bridges' own guards unchanged (bounds, rate limit) and survive the set-point's encoding,
or the device's writes could not be matched to them.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from tse_drivers.command_guard import CommandGuard
from tse_drivers.registers import load_register_map
from tse_drivers.tag_table import load_tag_table

BENCH = Path(__file__).resolve().parents[1] / 'bench' / 'bench_drivers.py'


@pytest.fixture(scope='module')
def bench():
    spec = importlib.util.spec_from_file_location('bench_drivers', BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules['bench_drivers'] = mod
    try:
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop('bench_drivers', None)


def test_wave_steps_by_one_and_turns_without_a_jump(bench):
    idx = [bench.wave_index(c, half=5) for c in range(23)]
    assert idx == [0, 1, 2, 3, 4, 5, 4, 3, 2, 1, 0, 1, 2, 3, 4, 5, 4, 3, 2, 1, 0, 1, 2]
    for c in (1, 999, 1000, 1001, 1999, 2000, 2001):
        v = bench.command_value(c, 140.0, 0.001)
        assert bench.command_index(v, 140.0, 0.001) == bench.wave_index(c)


@pytest.mark.parametrize('bridge', ['plc', 'feeder'])
@pytest.mark.parametrize('dt', [0.1, 0.02, 0.001])
def test_commands_pass_the_bridges_guards_unchanged(bench, bridge, dt):
    if bridge == 'plc':
        cmd = load_tag_table().command(bench.CMD_N)
        base, step = bench.BASE_N, bench.STEP_N
        encode, decode = (lambda y: cmd.raw_for(y)), cmd.scale.to_engineering
    else:
        cmd = load_register_map().command
        base, step = bench.BASE_FC, bench.STEP_FC
        encode, decode = cmd.field.encode, cmd.field.decode
    assert cmd.topic == (bench.CMD_N if bridge == 'plc' else bench.CMD_F)
    guard = CommandGuard(cmd.guard, remote=True)
    guard.sync(base, 0.0)                         # the device's initial set-point
    t = 0.0
    for c in range(1, 2 * bench.HALF_WAVE + 5):   # up, the turn, down, the second turn
        v = bench.command_value(c, base, step)
        assert cmd.guard.low <= v <= cmd.guard.high
        t += dt
        assert guard.command(v, t).reason is None
        y = guard.step(t)
        assert y == v                             # neither clamped nor ramped
        assert bench.command_index(decode(encode(y)), base, step) == bench.wave_index(c)
    assert guard.counters['rate_limited_steps'] == 0


def test_a_write_carries_the_latest_command_of_its_value(bench):
    commands = [(1.00, 1), (1.10, 2), (1.15, 3), (1.30, 4), (1.40, 1)]
    writes = [(0.90, 1),     # before any command: the bridge's take-over write
              (1.05, 1),     # command 0
              (1.20, 3),     # command 2 (command 1 was superseded before the cycle)
              (1.25, 3),     # a refresh of the same value: not counted again
              (1.45, 1)]     # command 4 (index 1 again, the latest one published)
    assert bench.match_writes(commands, writes) == [1.05, None, 1.20, None, 1.45]


def test_a_write_beyond_the_horizon_is_not_matched(bench):
    assert bench.match_writes([(0.0, 7)], [(6.0, 7)], horizon_s=5.0) == [None]
    assert bench.match_writes([(0.0, 7)], [(4.0, 7)], horizon_s=5.0) == [4.0]
