"""The recorder node over DDS: a real recorder process, the test process publishing.

Each test claims its own ROS domain in 70..79, starts ``python -m tse_bringup.recorder_node``
and publishes from a :class:`TestNode` in a private context only once the recorder's
subscription has matched (polled, never a fixed sleep), so every published message counts.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from rclpy.qos import QoSProfile, ReliabilityPolicy

from tse_bringup.bag_reader import BagIncompleteError, bag_info, read_bag_series
from tse_bringup.bag_recover import count_mcap_messages, recover_bag
from tse_bringup.bag_writer import RECORDING_MARKER
from tse_bringup.middleware import middleware_env
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode, claim_domain_id, \
    wait_until

RECORDER = '/tse/recorder'
S = 1_000_000_000


@pytest.fixture
def domain():
    with claim_domain_id(70, 79) as lease:
        yield lease.domain_id


def start_recorder(domain: int, out, **params) -> NodeSubprocess:
    base = {'output_dir': str(out), 'bag_name': 'bag', 'discovery_period_s': 0.2,
            'flush_period_s': 0.2}
    base.update(params)
    return NodeSubprocess('tse_bringup.recorder_node', domain, namespace='/tse', params=base)


def reliable(depth: int = 1000) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def recorder_status(box: list, component: str = '') -> dict[str, str] | None:
    """Key/values of the recorder's latest diagnostic status (or its ``component``)."""
    name = RECORDER + (f': {component}' if component else '')
    for arr in reversed(box):
        for st in arr.status:
            if st.name == name:
                return {kv.key: kv.value for kv in st.values} | {'_level': st.level[0],
                                                                 '_message': st.message}
    return None


def publish_paced(pubs, count: int, rate_hz: float, first: int = 0,
                  stop=lambda k: False) -> int:
    """Publish value k on every publisher at t0 + k / rate; return how many were sent."""
    from std_msgs.msg import Float64
    t0 = time.monotonic()
    for k in range(count):
        delay = t0 + k / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if stop(k):
            return k
        for p in pubs:
            p.publish(Float64(data=float(first + k)))
    return count


def test_records_every_message_and_closes_on_sigterm(domain, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64, String
    topics = ['/tse/die/melt_temperature', '/tse/die/melt_pressure', '/tse/drive/screw_speed']
    from tse_bringup.realtime import thread_nice_values
    # nice 3: raising it is allowed to anyone; every thread has it, the recording one too
    with TestNode(domain) as test, start_recorder(domain, tmp_path, nice=3) as rec:
        diags = test.subscribe(DiagnosticArray, '/diagnostics')
        pubs = [test.node.create_publisher(Float64, t, reliable()) for t in topics]
        events = test.node.create_publisher(String, '/tse/events', reliable())
        other = test.node.create_publisher(Float64, '/line2/die/melt_temperature', reliable())
        test.wait_until(lambda: all(p.get_subscription_count() for p in [*pubs, events]),
                        20.0, what='recorder subscribed')
        # the recording thread (it subscribes) runs by now
        assert 'nice 3 for' in rec.output()
        assert thread_nice_values(rec.pid) == {3}, rec.output()
        t_start = time.time_ns()
        publish_paced(pubs, 200, 200.0)
        for k in range(5):
            events.publish(String(data=f'{{"k": {k}}}'))
        other.publish(Float64(data=1.0))
        t_end = time.time_ns()
        mcap = tmp_path / 'bag' / 'bag.mcap'
        wait_until(lambda: all(count_mcap_messages(mcap).get(t, 0) == 200 for t in topics),
                   10.0, what='all messages flushed to disk')
        test.wait_until(lambda: (recorder_status(diags, 'topics') or {}).get(topics[0])
                        == '200', 10.0, what='recorder diagnostics')
        st = recorder_status(diags)
        assert st['bag'] == str(tmp_path / 'bag') and st['storage'] == 'mcap'
        assert st['lost'] == '0' and st['_level'] == 0

        # live parameter changes: rejected with a reason, or applied
        res = test.set_parameters(RECORDER, {'flush_period_s': 2.0})[0]
        assert not res.successful and 'out of range' in res.reason and 'Max: 0.5' in res.reason
        res = test.set_parameters(RECORDER, {'storage': 'sqlite3'})[0]
        assert not res.successful and 'read-only' in res.reason
        res = test.set_parameters(RECORDER, {'topics': ['!die/*']})[0]
        assert not res.successful and 'only exclusions' in res.reason
        assert test.set_parameters(RECORDER, {'flush_period_s': 0.3})[0].successful
        assert test.get_parameters(RECORDER, ['flush_period_s']) == [0.3]
        d_flush, d_dir = test.describe_parameters(RECORDER, ['flush_period_s', 'output_dir'])
        assert d_flush.floating_point_range[0].from_value == 0.05
        assert d_flush.floating_point_range[0].to_value == 0.5
        assert d_dir.read_only and 'bag directory' in d_dir.description
        graph_hash = str(test.node.get_publishers_info_by_topic(topics[0])[0].topic_type_hash)

        rec.signal(signal.SIGTERM)
        assert rec.wait(15.0) == 0, rec.output()
    assert 'closed bag' in rec.output() and f'{topics[0]}: 200' in rec.output()
    bag = tmp_path / 'bag'
    assert not (bag / RECORDING_MARKER).exists()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    by_topic = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    assert by_topic[topics[0]]['topic_metadata']['type_description_hash'] == graph_hash
    assert by_topic['/tse/events']['message_count'] == 5
    assert '/line2/die/melt_temperature' not in by_topic       # outside the namespace
    assert '/diagnostics' in by_topic
    series = read_bag_series(bag, topics)
    for topic in topics:
        t, v = series[topic]
        np.testing.assert_array_equal(v, np.arange(200.0))
        assert t_start <= t[0] and t[-1] <= time.time_ns() and np.all(np.diff(t) >= 0)
        assert t[-1] - t_end < 5 * S
    assert {x.name: x.count for x in bag_info(bag).topics}[topics[1]] == 200


def test_kill9_loses_at_most_one_second_and_tse_recover_rebuilds(domain, tmp_path):
    from std_msgs.msg import Float64
    rate = 100.0
    topics = ['/tse/zone_a/melt_pressure', '/tse/zone_b/melt_pressure']
    with TestNode(domain) as test, start_recorder(domain, tmp_path, flush_period_s=0.5) as rec:
        pubs = [test.node.create_publisher(Float64, t, reliable()) for t in topics]
        test.wait_until(lambda: all(p.get_subscription_count() for p in pubs), 20.0,
                        what='recorder subscribed')
        t_kill = time.monotonic() + 1.7

        def kill_now(k: int) -> bool:
            if time.monotonic() >= t_kill:
                rec.signal(signal.SIGKILL)
                return True
            return False

        sent = publish_paced(pubs, 1000, rate, stop=kill_now)
        assert rec.wait(10.0) == -signal.SIGKILL
    bag = tmp_path / 'bag'
    assert (bag / RECORDING_MARKER).exists() and not (bag / 'metadata.yaml').exists()
    with pytest.raises(BagIncompleteError):
        read_bag_series(bag)
    report = recover_bag(bag)
    series = read_bag_series(bag, topics)
    for topic in topics:
        n = report.counts[topic]
        np.testing.assert_array_equal(series[topic][1], np.arange(float(n)))  # no holes
        assert sent - n <= rate * 1.0, f'{topic}: {sent} sent, {n} recovered'
        assert n > 0


def test_sim_time_stamps_held_start_and_sqlite(domain, tmp_path):
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64
    with TestNode(domain) as test, start_recorder(
            domain, tmp_path, storage='sqlite3', record_clock=True, use_sim_time=True) as rec:
        diags = test.subscribe(DiagnosticArray, '/diagnostics')
        clock = test.node.create_publisher(Clock, '/clock', reliable(10))
        pub = test.node.create_publisher(Float64, '/tse/x', reliable())
        # the recorder's time source and its recording subscription both match /clock
        test.wait_until(lambda: pub.get_subscription_count() and
                        clock.get_subscription_count() >= 2, 20.0, what='recorder subscribed')
        for v in (-1.0, -2.0, -3.0):                # before the clock starts: only -3 is kept
            pub.publish(Float64(data=v))
        test.wait_until(lambda: (recorder_status(diags, 'topics') or {}).get(
            'superseded /tse/x') == '2', 10.0, what='messages held before the clock')
        st = recorder_status(diags)
        assert int(st['held_before_clock']) >= 1 and st['_level'] == 1
        assert 'clock has not started' in st['_message']

        def sim_now(s: float) -> Clock:
            return Clock(clock=Time(sec=int(s), nanosec=round((s % 1) * 1e9)))

        clock.publish(sim_now(100.0))
        for k in range(50):                  # a burst: 50 sim steps within a few milliseconds
            clock.publish(sim_now(100.0 + 0.1 * (k + 1)))
            pub.publish(Float64(data=float(k)))
        test.wait_until(lambda: (recorder_status(diags, 'topics') or {}).get('/tse/x') == '51',
                        10.0, what='all recorded')
        rec.signal(signal.SIGINT)
        assert rec.wait(15.0) == 0, rec.output()
    info = bag_info(tmp_path / 'bag')
    assert info.storage == 'sqlite3'
    assert {t.name: t.count for t in info.topics}['/clock'] == 51
    t, v = read_bag_series(tmp_path / 'bag', ['/tse/x'])['/tse/x']
    np.testing.assert_array_equal(v, [-3.0, *range(50)])
    assert 100 * S <= t[0] <= t[1]              # held: stamped when the clock started
    # each x_k was published after clock 100 + 0.1 (k + 1) s and before the next clock: its
    # publication time in sim time is exactly that, however late the recorder took it
    np.testing.assert_array_equal(t[1:], 100 * S + (np.arange(1, 51) * S) // 10)


def test_bad_configuration_fails_fast_naming_the_key(domain, tmp_path):
    params_file = tmp_path / 'p.yaml'
    params_file.write_text(yaml.safe_dump({'/tse/recorder': {'ros__parameters': {
        'flush_period': 0.5}}}))
    broken = tmp_path / 'broken.yaml'
    broken.write_text('/tse/recorder: {ros__parameters: [unclosed\n')
    (tmp_path / 'taken').mkdir()
    cases = [
        (dict(params={'flush_period_s': 5.0}), 'parameter flush_period_s: Invalid parameter'),
        (dict(params_file=params_file), "unknown parameter(s) ['flush_period']"),
        (dict(params={'storage': 'zip'}), "storage='zip' is not one of"),
        (dict(params={'output_dir': str(tmp_path), 'bag_name': 'taken'}), 'exists already'),
        (dict(params_file=broken), 'malformed'),
    ]
    procs = [(NodeSubprocess('tse_bringup.recorder_node', domain, namespace='/tse', **kw), why)
             for kw, why in cases]
    for proc, why in procs:
        assert proc.wait(30.0) == 2, proc.output()
        assert why in proc.output()


def test_tse_record_runs_the_recorder_until_ctrl_c(domain, tmp_path):
    from std_msgs.msg import Float64
    env = middleware_env(domain_id=domain)
    cmd = [sys.executable, '-m', 'tse_bringup.cli', 'record', 'die/*', '-o', str(tmp_path),
           '-n', 'cli_bag', '--flush-period', '0.2']
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        with TestNode(domain) as test:
            pub = test.node.create_publisher(Float64, '/tse/die/melt_pressure', reliable())
            skipped = test.node.create_publisher(Float64, '/tse/drive/torque', reliable())
            test.wait_until(lambda: pub.get_subscription_count() == 1, 20.0,
                            what='tse record subscribed')
            publish_paced([pub, skipped], 20, 100.0)
            mcap = tmp_path / 'cli_bag' / 'cli_bag.mcap'
            wait_until(lambda: count_mcap_messages(mcap).get('/tse/die/melt_pressure') == 20,
                       10.0, what='flushed')
            assert skipped.get_subscription_count() == 0
        os.killpg(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=15.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, out
    assert {t.name: t.count for t in bag_info(tmp_path / 'cli_bag').topics} == {
        '/tse/die/melt_pressure': 20}


# -- ~/start and ~/stop ---------------------------------------------------------------------

class _Paced:
    """Publishes 0, 1, 2, ... on ``pub`` at ``rate_hz`` from a thread until closed."""

    def __init__(self, pub, rate_hz: float = 20.0) -> None:
        import threading
        self.pub, self.period, self.sent = pub, 1.0 / rate_hz, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        from std_msgs.msg import Float64
        t0 = time.monotonic()
        while not self._stop.wait(max(0.0, t0 + self.sent * self.period - time.monotonic())):
            self.pub.publish(Float64(data=float(self.sent)))
            self.sent += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


def trigger(test: TestNode, verb: str) -> tuple[bool, str]:
    from std_srvs.srv import Trigger
    res = test.call(Trigger, f'{RECORDER}/{verb}', Trigger.Request(), timeout_s=20.0)
    return bool(res.success), res.message


def wait_status(test: TestNode, diags: list, pred, what: str, timeout_s: float = 10.0) -> dict:
    """The first recorder status published after now that satisfies ``pred``."""
    n0 = len(diags)
    test.wait_until(lambda: (st := recorder_status(diags[n0:])) is not None and pred(st),
                    timeout_s, what=what)
    return recorder_status(diags[n0:])


def recorded(bag, topic: str = '/tse/x') -> int:
    return count_mcap_messages(bag / f'{bag.name}.mcap').get(topic, 0)


def check_two_bags(first, second, summary_first: str, summary_second: str) -> None:
    """Both closed and readable, without holes, the second one after the first."""
    series = []
    for bag, summary in ((first, summary_first), (second, summary_second)):
        assert not (bag / RECORDING_MARKER).exists() and (bag / 'metadata.yaml').exists()
        counts = {t.name: t.count for t in bag_info(bag).topics}
        assert summary.startswith(f'closed bag {bag} (mcap): {sum(counts.values())} messages, '
                                  f'{len(counts)} topics, ')
        t, v = read_bag_series(bag, ['/tse/x'])['/tse/x']
        assert len(v) >= 10 and np.all(np.diff(v) == 1.0) and np.all(np.diff(t) >= 0)
        series.append((t, v))
    (t1, v1), (t2, v2) = series
    assert t2[0] > t1[-1] and v2[0] > v1[-1]


def test_start_stop_services_autostart_false_default_names(domain, tmp_path):
    """Idle until ~/start, start -> stop -> start -> stop: two new bags, answers, diagnostics."""
    import re
    from datetime import datetime, timedelta

    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64

    from tse_bringup.bag_writer import default_bag_name
    out = tmp_path / 'bags'
    out.mkdir()
    # the default names of the coming two minutes are taken: a start in the same second as
    # another bag must append a suffix instead of failing or reusing the directory
    now = datetime.now()
    taken = {out / default_bag_name(now + timedelta(seconds=i)) for i in range(-1, 120)}
    for d in taken:
        d.mkdir()
    with TestNode(domain) as test, start_recorder(      # "''": the empty string in YAML
            domain, out, bag_name="''", autostart=False) as rec:
        diags = test.subscribe(DiagnosticArray, '/diagnostics')
        pub = test.node.create_publisher(Float64, '/tse/x', reliable())
        paced = _Paced(pub)
        try:
            st = wait_status(test, diags, lambda s: True, 'first diagnostics', 20.0)
            assert st['_message'] == 'idle: waiting for ~/start' and st['_level'] == 0
            assert st['recording'] == 'false' and st['bag'] == ''
            d_auto, = test.describe_parameters(RECORDER, ['autostart'])
            assert d_auto.read_only and '~/start' in d_auto.description
            assert trigger(test, 'stop') == (False, 'not recording')
            assert set(out.iterdir()) == taken and pub.get_subscription_count() == 0

            ok, msg = trigger(test, 'start')
            assert ok and msg.startswith(f'recording to {out}/'), msg
            first = out / msg.rsplit('/', 1)[1]
            assert re.fullmatch(r'tse_\d{8}_\d{6}_2', first.name) and first.is_dir()
            assert trigger(test, 'start') == (False, f'already recording to {first}')
            test.wait_until(lambda: pub.get_subscription_count() == 1, 10.0,
                            what='recorder subscribed')
            wait_until(lambda: recorded(first) >= 10, 10.0, what='first bag flushed')
            st = wait_status(test, diags, lambda s: s['recording'] == 'true', 'recording')
            assert st['bag'] == str(first) and st['_message'].startswith('recording ')

            ok, summary_first = trigger(test, 'stop')
            assert ok, summary_first
            assert trigger(test, 'stop') == (False, 'not recording')
            st = wait_status(test, diags, lambda s: s['recording'] == 'false', 'stopped')
            assert st['_message'] == f'stopped; last bag {first}' and st['_level'] == 0
            assert st['bag'] == str(first)
            test.wait_until(lambda: pub.get_subscription_count() == 0, 10.0,
                            what='subscription destroyed')

            ok, msg = trigger(test, 'start')
            assert ok and msg.startswith(f'recording to {out}/'), msg
            second = out / msg.rsplit('/', 1)[1]
            assert second != first and re.fullmatch(r'tse_\d{8}_\d{6}_\d+', second.name)
            test.wait_until(lambda: pub.get_subscription_count() == 1, 10.0,
                            what='recorder subscribed again')
            wait_until(lambda: recorded(second) >= 10, 10.0, what='second bag flushed')
            st = wait_status(test, diags, lambda s: s['bag'] == str(second), 'second bag')
            assert st['recording'] == 'true'
            ok, summary_second = trigger(test, 'stop')
            assert ok, summary_second
        finally:
            paced.close()
        rec.signal(signal.SIGTERM)
        assert rec.wait(15.0) == 0, rec.output()
    assert set(out.iterdir()) == taken | {first, second}
    check_two_bags(first, second, summary_first, summary_second)
    assert f'closed bag {first}' in rec.output() and f'closed bag {second}' in rec.output()


def test_restart_with_bag_name_suffix_and_unusable_output_dir(domain, tmp_path):
    """autostart: ~/stop, a failing ~/start (node keeps running), ~/start -> bag_2, SIGTERM."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64
    out = tmp_path / 'out'
    with TestNode(domain) as test, start_recorder(domain, out) as rec:
        diags = test.subscribe(DiagnosticArray, '/diagnostics')
        pub = test.node.create_publisher(Float64, '/tse/x', reliable())
        paced = _Paced(pub)
        try:
            first = out / 'bag'
            test.wait_until(lambda: pub.get_subscription_count() == 1, 20.0,
                            what='recorder subscribed')
            wait_until(lambda: recorded(first) >= 10, 10.0, what='first bag flushed')
            st = wait_status(test, diags, lambda s: s['recording'] == 'true', 'recording')
            assert st['bag'] == str(first)
            ok, summary_first = trigger(test, 'stop')
            assert ok, summary_first

            (tmp_path / 'moved').mkdir()
            out.rename(tmp_path / 'moved' / 'out')
            out.write_text('a file where the bags should go')
            ok, msg = trigger(test, 'start')
            assert not ok and msg.startswith(f'cannot start recording: cannot create bag {out}/'
                                             'bag: '), msg
            st = wait_status(test, diags, lambda s: s['_level'] == 2, 'start failure')
            assert st['_message'].startswith(f'stopped; last bag {first}: start failed: ')
            assert st['recording'] == 'false' and rec.popen.poll() is None

            out.unlink()
            (tmp_path / 'moved' / 'out').rename(out)
            assert trigger(test, 'start') == (True, f'recording to {out}/bag_2')
            second = out / 'bag_2'
            test.wait_until(lambda: pub.get_subscription_count() == 1, 10.0,
                            what='recorder subscribed again')
            wait_until(lambda: recorded(second) >= 10, 10.0, what='second bag flushed')
            st = wait_status(test, diags, lambda s: s['bag'] == str(second), 'second bag')
            assert st['recording'] == 'true' and st['_level'] == 0
        finally:
            paced.close()
        rec.signal(signal.SIGTERM)             # closes the second bag like ~/stop
        assert rec.wait(15.0) == 0, rec.output()
    assert sorted(p.name for p in out.iterdir()) == ['bag', 'bag_2']
    summary_second = next(line for line in rec.output().splitlines()
                          if f'closed bag {second} ' in line)
    check_two_bags(first, second, summary_first,
                   summary_second[summary_second.index('closed bag'):])
