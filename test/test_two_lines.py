"""Two simulated extruders side by side in one domain: own clocks, refusals, recorders."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from tse_bringup.graph_description import GraphDescription
from tse_bringup.launcher import ClockConflict, GraphLauncher
from tse_bringup.middleware import middleware_env


def test_two_lines_run_side_by_side_with_their_own_clock(domain_id, test_node):
    graph = GraphDescription.load('sim')
    lines: list[str] = []
    launchers = [GraphLauncher(graph.with_overrides(
        {'extruder_sim': {'seed': i, 'real_time_factor': 5.0}}, namespace=f'line{i}/tse'),
        domain_id=domain_id, use_sim_time=True, private_clock=True, log_sink=lines.append)
        for i in (1, 2)]
    try:
        for launcher in launchers:
            launcher.start()
        for launcher in launchers:
            launcher.wait_ready(30.0)
        speed = {i: test_node.subscribe(Float64, f'/line{i}/tse/drive/screw_speed')
                 for i in (1, 2)}
        clocks = {i: test_node.subscribe(Clock, f'/line{i}/tse/clock') for i in (1, 2)}
        shared = test_node.subscribe(Clock, '/clock')
        test_node.wait_until(lambda: all(len(speed[i]) > 5 and clocks[i] for i in (1, 2)),
                             20.0, what='both lines publishing')
        cmd = test_node.node.create_publisher(Float64, '/line1/tse/drive/screw_speed/command', 10)
        test_node.wait_until(lambda: cmd.get_subscription_count() > 0, 10.0, what='sim sub')

        def line1_moved() -> bool:
            cmd.publish(Float64(data=150.0))
            return speed[1][-1].data > 148.0

        test_node.wait_until(line1_moved, 30.0, what='line 1 speed following its command')
        assert 139.0 < speed[2][-1].data < 143.0, 'line 2 must not see line 1 commands'
        assert not shared, 'private clocks: nothing on /clock'
    finally:
        for launcher in launchers:
            launcher.close()


def _tse_up(domain_id: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'tse_bringup.cli', 'up', *args],
                            env=middleware_env(domain_id=domain_id), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _ready_line(proc: subprocess.Popen) -> str:
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if 'ready in' in line:
            threading.Thread(target=proc.stdout.read, daemon=True).start()   # keep draining
            return line
    raise AssertionError('graph not ready:\n' + ''.join(seen))


def _stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    return proc.returncode


def _clock_publishers(test_node, topic: str) -> set[tuple[str, str]]:
    return {(i.node_namespace, i.node_name)
            for i in test_node.node.get_publishers_info_by_topic(topic)}


def test_tse_up_gives_a_namespaced_line_its_own_clock(domain_id, test_node):
    """As the README says: ``tse up sim`` beside ``tse up sim --namespace line2/tse``."""
    line1 = _tse_up(domain_id, 'sim', '--set', 'extruder_sim.real_time_factor=5')
    line2 = _tse_up(domain_id, 'sim', '--namespace', 'line2/tse',
                    '--set', 'extruder_sim.real_time_factor=5', '--set', 'extruder_sim.seed=2')
    try:
        assert 'sim time on /clock' in _ready_line(line1)
        assert 'sim time on /line2/tse/clock' in _ready_line(line2)
        shared = test_node.subscribe(Clock, '/clock')
        own = test_node.subscribe(Clock, '/line2/tse/clock')
        test_node.wait_until(lambda: len(shared) > 5 and len(own) > 5, 30.0,
                             what='both clocks ticking')
        # an endpoint can be discovered before its node's name (_NODE_NAME_UNKNOWN_): poll
        test_node.wait_until(lambda: _clock_publishers(test_node, '/clock') == {
            ('/tse', 'extruder_sim')}, 10.0, what='/clock published by line 1 only')
        test_node.wait_until(lambda: _clock_publishers(test_node, '/line2/tse/clock') == {
            ('/line2/tse', 'extruder_sim')}, 10.0, what='/line2/tse/clock by line 2 only')
        stamps = [m.clock.sec + 1e-9 * m.clock.nanosec for m in list(shared)]
        assert all(b >= a for a, b in zip(stamps, stamps[1:])), 'one sim time on /clock'
    finally:
        codes = [_stop(line1), _stop(line2)]
    assert codes == [0, 0]


SECOND_SIMULATORS = {'same_namespace': ['sim'],
                     'shared_clock': ['sim', '--namespace', 'line2/tse', '--shared-clock']}


def test_a_second_simulator_on_a_busy_clock_is_refused(domain_id, test_node):
    """Both ways onto a busy /clock, against one running line (one start instead of two)."""
    line1 = _tse_up(domain_id, 'sim')
    try:
        _ready_line(line1)
        for case, second in SECOND_SIMULATORS.items():
            t0 = time.monotonic()
            refused = subprocess.run(
                [sys.executable, '-m', 'tse_bringup.cli', 'up', *second, '--duration', '20'],
                env=middleware_env(domain_id=domain_id), capture_output=True, text=True,
                timeout=120)
            took = time.monotonic() - t0
            assert refused.returncode == 2, (case, refused.stdout + refused.stderr)
            assert ('refusing to start' in refused.stderr
                    and '/clock already has a publisher' in refused.stderr
                    and '/tse/extruder_sim' in refused.stderr), (case, refused.stderr)
            assert took < 20.0, f'{case}: refused after {took:.1f} s'
            # the test node may not have discovered line 1's clock yet (0.02-3 s): poll
            test_node.wait_until(lambda: _clock_publishers(test_node, '/clock') == {
                ('/tse', 'extruder_sim')}, 10.0, what=f'{case}: /clock published by line 1 only')
    finally:
        assert _stop(line1) == 0


def test_launcher_refuses_a_second_clock_publisher_on_a_shared_clock(domain_id):
    lines: list[str] = []
    first = GraphLauncher(GraphDescription.load('sim'), domain_id=domain_id,
                          use_sim_time=True, log_sink=lines.append)
    second = GraphLauncher(GraphDescription.load('sim').with_overrides(namespace='line2/tse'),
                           domain_id=domain_id, use_sim_time=True, private_clock=False,
                           log_sink=lines.append)
    try:
        first.start()
        first.wait_ready(30.0)
        with pytest.raises(ClockConflict, match='/clock already has a publisher'):
            second.start()
        assert not second.processes, 'nothing of the second graph was started'
    finally:
        second.close()
        first.close()


def _bag_stamps(bag: Path, topic: str) -> np.ndarray:
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return np.array([t for _, t, _ in reader.messages(connections=conns)]) * 1e-9


def test_recorder_of_a_namespaced_line_stamps_with_its_own_clock(domain_id, test_node,
                                                                 tmp_path):
    fast = _tse_up(domain_id, 'sim', '--set', 'extruder_sim.real_time_factor=20')
    try:
        _ready_line(fast)
        shared = test_node.subscribe(Clock, '/clock')
        test_node.wait_until(lambda: shared and shared[-1].clock.sec > 60, 60.0,
                             what='line 1 a minute ahead')
        slow = subprocess.run(
            [sys.executable, '-m', 'tse_bringup.cli', 'up', 'sim_recorded', '--namespace',
             'line2/tse', '--duration', '4', '--set', 'extruder_sim.real_time_factor=2',
             '--set', f'recorder.output_dir={tmp_path}', '--set', 'recorder.bag_name=line2',
             '--set', 'recorder.record_clock=true'],
            env=middleware_env(domain_id=domain_id), capture_output=True, text=True,
            timeout=180)
        assert slow.returncode == 0, slow.stdout[-3000:] + slow.stderr
        line1_now = shared[-1].clock.sec
    finally:
        assert _stop(fast) == 0
    bag = tmp_path / 'line2'
    own = _bag_stamps(bag, '/line2/tse/clock')
    tm = _bag_stamps(bag, '/line2/tse/die/melt_temperature')
    assert own.size > 10 and tm.size > 10
    # line 2 ran a few seconds at 2x: its stamps are its own sim time, far behind line 1's
    assert tm.max() <= own.max() + 0.2 < line1_now - 30.0, (tm.max(), own.max(), line1_now)
    assert np.all(np.diff(tm) >= 0.0)


def test_launcher_refuses_when_another_node_already_publishes_the_clock(domain_id, test_node):
    """Not a launcher of this machine (e.g. a bag replay or another host): seen over DDS."""
    from builtin_interfaces.msg import Time
    clock = test_node.node.create_publisher(Clock, '/clock', 10)
    clock.publish(Clock(clock=Time(sec=1)))
    launcher = GraphLauncher(GraphDescription.load('sim'), domain_id=domain_id,
                             use_sim_time=True, log_sink=lambda _line: None)
    try:
        with pytest.raises(ClockConflict, match=r'/clock already has a publisher .*'
                           r'/tse_test_client'):
            launcher.start()        # usually seen here, in the first second ...
            launcher.wait_ready(60.0)   # ... else while the graph comes up
    finally:
        launcher.close()
