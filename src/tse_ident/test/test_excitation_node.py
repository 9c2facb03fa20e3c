"""The excitation node over loopback DDS: play, progress, metadata, and the three aborts.

Each test runs the node as a real process on its own ROS domain (60-69) and waits for
discovery by polling; the node is held back by its controller-mode gate until the test's
subscriptions are matched.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from tse_bringup.middleware import configure_middleware, middleware_env
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode, claim_domain_id

from tse_ident import excitation_design as xd

configure_middleware()

NS = '/tse'
CMD = f'{NS}/drive/screw_speed/command'
PERIOD = 0.05
RATE = 5.0          # rpm/s (default screw-speed rate limit)


@pytest.fixture
def domain():
    with claim_domain_id(60, 69) as lease:
        yield lease.domain_id


def _sequence(tmp_path, values, hold):
    path = tmp_path / 'seq.json'
    seq = xd.steps(values, hold, unit='rpm', channel='drive/screw_speed/command')
    path.write_text(seq.to_json())
    return path


class Rig:
    """The node process, a client with subscriptions, and the 'manual' gate."""

    def __init__(self, domain_id, seq_file, listen=True, **params):
        self.client = TestNode(domain_id, name='excitation_test')
        n = self.client.node
        self.cmd = self.client.subscribe(Float64, CMD) if listen else []
        self.progress = self.client.subscribe(Float64, f'{NS}/excitation/progress')
        self.meta: list[String] = []
        latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        n.create_subscription(String, f'{NS}/excitation/metadata', self.meta.append, latched)
        self.mode = n.create_publisher(String, f'{NS}/controller/mode', 10)
        self.temp = n.create_publisher(Float64, f'{NS}/die/melt_temperature', 10)
        all_params = {'sequence_files': [str(seq_file)], 'period_s': PERIOD,
                      'controller_mode_topic': 'controller/mode'}
        all_params.update(params)
        self.proc = NodeSubprocess('tse_ident.excitation_node', domain_id, namespace=NS,
                                   params=all_params)

    def go(self, first_command=True):
        c = self.client
        c.wait_until(lambda: c.node.count_publishers(CMD) > 0
                     and c.node.count_publishers(f'{NS}/excitation/progress') > 0
                     and self.mode.get_subscription_count() > 0
                     and self.temp.get_subscription_count() > 0, 30.0,
                     what='excitation node discovered')
        self.mode.publish(String(data='manual'))
        if first_command:
            c.wait_until(lambda: len(self.cmd) > 0, 20.0, what='first command')

    def wait_exit(self, timeout=30.0):
        self.client.wait_until(lambda: self.proc.popen.poll() is not None, timeout,
                               what='node exit')
        self.client.spin(0.3)                                  # drain the last messages
        return self.proc.popen.returncode

    def commands(self):
        return np.array([m.data for m in self.cmd])

    def close(self):
        self.proc.stop()
        self.client.close()


@pytest.fixture
def rig_factory(domain):
    rigs = []

    def make(seq_file, listen=True, **params):
        r = Rig(domain, seq_file, listen, **params)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def _assert_rate_limited(cmd, start=140.0):
    steps = np.abs(np.diff(np.r_[start, cmd]))
    assert np.max(steps) <= RATE * PERIOD * 1.5 + 1e-9, np.max(steps)   # timer jitter margin


def test_plays_the_sequence_and_exits_0(rig_factory, tmp_path):
    rig = rig_factory(_sequence(tmp_path, [141.0, 139.0], 0.6))
    rig.go()
    code = rig.wait_exit()
    assert code == 0, rig.proc.output()
    cmd = rig.commands()
    _assert_rate_limited(cmd)
    assert np.isclose(cmd.max(), 141.0) and np.isclose(cmd.min(), 139.0)
    assert cmd[-1] == 140.0                                    # back at nominal
    prog = [m.data for m in rig.progress]
    assert prog[-1] == 1.0 and np.all(np.diff(prog) >= 0)
    first, last = json.loads(rig.meta[0].data), json.loads(rig.meta[-1].data)
    assert first['state'] == 'playing' and last['state'] == 'done'
    assert first['channels'][0]['sequence']['values'] == [141.0, 139.0]
    assert first['channels'][0]['rate_limit'] == RATE
    assert 'excitation  ' in rig.proc.output() and '%' in rig.proc.output()


def test_waits_for_a_receiver_and_loses_no_value(rig_factory, tmp_path):
    rig = rig_factory(_sequence(tmp_path, [141.0], 0.6), listen=False)
    rig.go(first_command=False)
    rig.client.wait_until(lambda: 'waiting for a subscriber on drive/screw_speed/command'
                          in rig.proc.output(), 20.0, what='waiting log')
    assert rig.progress == [] and rig.meta == []       # nothing played into the void
    rig.cmd = rig.client.subscribe(Float64, CMD)
    assert rig.wait_exit() == 0
    cmd = rig.commands()
    assert cmd[0] == 140.0                             # the first tick: the start value
    _assert_rate_limited(cmd)


def test_abort_service_ramps_to_nominal_and_exits_3(rig_factory, tmp_path):
    rig = rig_factory(_sequence(tmp_path, [150.0, 130.0], 100.0))
    rig.go()
    rig.client.wait_until(lambda: rig.commands()[-1] > 142.0, 20.0, what='ramp up')
    res = rig.client.call(Trigger, f'{NS}/excitation/abort', Trigger.Request())
    assert res.success and 'nominal' in res.message
    assert rig.wait_exit() == 3
    cmd = rig.commands()
    _assert_rate_limited(cmd)
    assert cmd[-1] == 140.0 and cmd.max() < 150.0
    last = json.loads(rig.meta[-1].data)
    assert last['state'] == 'aborted' and last['reason'] == 'abort service called'


def test_leaving_the_safe_band_aborts(rig_factory, tmp_path):
    rig = rig_factory(_sequence(tmp_path, [130.0, 150.0], 100.0),
                      **{'safe_band.melt_temperature': [200.0, 220.0]})
    rig.go()
    rig.client.wait_until(lambda: rig.commands()[-1] < 138.0, 20.0, what='ramp down')
    rig.temp.publish(Float64(data=225.0))
    assert rig.wait_exit() == 3
    cmd = rig.commands()
    _assert_rate_limited(cmd)
    assert cmd[-1] == 140.0
    reason = json.loads(rig.meta[-1].data)['reason']
    assert 'die/melt_temperature = 225 left its safe band [200, 220]' in reason


def test_sigint_ramps_to_nominal_before_exit(rig_factory, tmp_path):
    rig = rig_factory(_sequence(tmp_path, [150.0], 100.0))
    rig.go()
    rig.client.wait_until(lambda: rig.commands()[-1] > 143.0, 20.0, what='ramp up')
    rig.proc.signal(signal.SIGINT)
    assert rig.wait_exit() == 3
    cmd = rig.commands()
    _assert_rate_limited(cmd)
    assert cmd[-1] == 140.0
    assert json.loads(rig.meta[-1].data)['reason'] == 'signal SIGINT'


def test_bad_sequence_is_a_configuration_error(tmp_path, domain):
    bad = tmp_path / 'bad.json'
    bad.write_text(xd.steps([200.0], 1.0, channel='drive/screw_speed/command').to_json())
    env = middleware_env(domain_id=domain)
    r = subprocess.run([sys.executable, '-m', 'tse_ident.excitation_node', '--ros-args', '-p',
                        f'sequence_files:=[{bad}]'], capture_output=True, text=True,
                       timeout=60, env=env)
    assert r.returncode == 2
    assert 'outside [110.0, 170.0]' in r.stderr


def test_controller_leaving_manual_stops_commands_at_once(rig_factory, tmp_path):
    rig = rig_factory(_sequence(tmp_path, [150.0], 100.0))
    rig.go()
    rig.client.wait_until(lambda: rig.commands()[-1] > 142.0, 20.0, what='ramp up')
    rig.mode.publish(String(data='auto'))
    assert rig.wait_exit() == 3
    assert rig.commands()[-1] > 142.0                  # no ramp: the controller owns them
    assert json.loads(rig.meta[-1].data)['reason'] == 'controller left manual'
