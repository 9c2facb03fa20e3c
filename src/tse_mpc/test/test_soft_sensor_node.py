"""Node tests of ``soft_sensor`` over loopback DDS, driven by a test-owned /clock (sim time).

Each tick publishes T_m, P_m, N and F, advances /clock by 1 s and waits for the node's
status of that step (lock step). The node reads a soft-sensor file written here with known
coefficients, so every published value is checked against its formula.
"""
from __future__ import annotations

import math
import time

import pytest
import yaml

from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode
from tse_mpc.soft_sensor import (Regression, save_soft_sensor_file, soft_sensor_to_dict,
                                 SoftSensorModel)

NS = '/tse'
FQN = f'{NS}/soft_sensor'
C0, A_T, A_P = math.log(4.9), -0.229, -0.0005
D0, E_T, KAPPA = math.log(917.0), 0.125, -0.545
COV = (1e-4, 1e-3, 1e-7)
SIGMA = 0.03


def _reg(coeffs, sigma):
    return Regression(coefficients=coeffs, covariance=tuple(
        tuple(COV[i] if i == j else 0.0 for j in range(3)) for i in range(3)),
        residual_sigma=sigma, r_squared=0.99, samples=20)


def _model(process='thesis_ch6'):
    return SoftSensorModel(name='node_test', ts=1.0, process_model_name=process,
                           process_model_file=process, melt_index=_reg((C0, A_T, A_P), SIGMA),
                           viscosity=_reg((D0, E_T, 0.0), 0.02),
                           viscosity_per_ln_melt_index=KAPPA,
                           provenance={'record': 'node test', 'samples': 20,
                                       'r_squared': 0.99, 'date': '2026-01-01T00:00:00Z'})


def _expected(r_t, r_p, bias=0.0):
    ln_mi = C0 + A_T * r_t + A_P * r_p + bias
    x = (1.0, r_t, r_p)
    sigma = math.sqrt(sum(c * v * v for c, v in zip(COV, x)) + SIGMA ** 2)
    return math.exp(ln_mi), math.exp(ln_mi) * sigma, math.exp(D0 + E_T * r_t + KAPPA * bias)


class Rig:
    """The test side: inputs, lab results, /clock; collects every output."""

    def __init__(self, client: TestNode) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64, Float64MultiArray, String

        from tse_bringup.qos import LATCHED_QOS
        self.client = client
        n = client.node
        self.pubs = {k: n.create_publisher(Float64, f'{NS}/{t}', 10) for k, t in (
            ('tm', 'die/melt_temperature'), ('pm', 'die/melt_pressure'),
            ('n', 'drive/screw_speed'), ('f', 'feeder/feed_rate'))}
        self.lab = n.create_publisher(Float64MultiArray, f'{NS}/quality/lab/result',
                                      LATCHED_QOS)
        self.clock = n.create_publisher(Clock, '/clock', 10)
        self.mi = client.subscribe(Float64, f'{NS}/quality/melt_index')
        self.std = client.subscribe(Float64, f'{NS}/quality/melt_index/std')
        self.visc = client.subscribe(Float64, f'{NS}/quality/viscosity')
        self.bias = client.subscribe(Float64, f'{NS}/quality/melt_index/bias')
        self.status = client.subscribe(String, f'{NS}/quality/soft_sensor/status')
        self.diags = client.subscribe(DiagnosticArray, '/diagnostics')
        self.t = 1000.0
        self.values = {'tm': 211.0, 'pm': 350.0, 'n': 140.0, 'f': 6.0}

    def wait_discovery(self) -> None:
        self.client.wait_until(
            lambda: all(p.get_subscription_count() > 0 for p in self.pubs.values())
            and self.lab.get_subscription_count() > 0
            and self.clock.get_subscription_count() > 0
            and self.client.node.count_publishers(f'{NS}/quality/soft_sensor/status') > 0,
            60.0, what='soft_sensor discovered')

    def _clock(self):
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        return Clock(clock=Time(sec=int(self.t), nanosec=0))

    def prime(self) -> None:
        """Advance /clock until the node steps once (its timer starts on the first /clock)."""
        for _ in range(40):
            self.publish()
            self.client.spin(0.05)
            self.t += 1.0
            self.clock.publish(self._clock())
            try:
                self.client.wait_until(lambda: len(self.status) > 0, 1.0, what='first step')
                return
            except TimeoutError:
                continue
        raise TimeoutError('soft_sensor never stepped')

    def publish(self, skip: tuple[str, ...] = ()) -> None:
        from std_msgs.msg import Float64
        for key, pub in self.pubs.items():
            if key not in skip:
                pub.publish(Float64(data=float(self.values[key])))

    def tick(self, skip: tuple[str, ...] = ()) -> str:
        self.publish(skip)
        self.client.spin(0.05)
        self.t += 1.0
        n0 = len(self.status)
        stamp = self._clock()

        def stepped() -> bool:
            self.clock.publish(stamp)      # /clock may be lost: repeat the same time
            return len(self.status) > n0
        self.client.wait_until(stepped, 20.0, what=f'step at {self.t}')
        self.client.spin(0.05)             # the step's other topics
        return self.status[-1].data

    def send_lab(self, data) -> None:
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension

        from tse_bringup.lab_result import LAB_RESULT_LABEL
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=LAB_RESULT_LABEL, size=4, stride=4)]
        msg.data = [float(v) for v in data]
        self.lab.publish(msg)

    def diag(self, since: int = 0):
        for arr in reversed(self.diags[since:]):
            for st in arr.status:
                if st.name == FQN:
                    return st, {kv.key: kv.value for kv in st.values}
        return None, {}


@pytest.fixture(scope='module')
def rig(domain, tmp_path_factory):
    path = save_soft_sensor_file(_model(), tmp_path_factory.mktemp('ss') / 'node_test.yaml')
    proc = NodeSubprocess('tse_mpc.soft_sensor_node', domain, namespace=NS, params={
        'use_sim_time': True, 'soft_sensor_file': str(path), 'warmup_s': 0.0,
        'residual_filter_tau_s': 0.0, 'stale_timeout_s': 2.5})
    client = TestNode(domain)
    r = Rig(client)
    try:
        r.wait_discovery()
        r.prime()
        yield proc, r
    finally:
        client.close()
        proc.stop()


def test_publishes_the_estimate_of_the_residuals(rig):
    proc, r = rig
    r.values.update(tm=213.0, pm=380.0)          # at nominal N, F: r_T = 2, r_P = 30
    statuses = [r.tick() for _ in range(3)]
    assert statuses[-1] == 'ok', (statuses, proc.output())
    mi, std, visc = _expected(2.0, 30.0)
    assert r.mi[-1].data == pytest.approx(mi, rel=1e-9)
    assert r.std[-1].data == pytest.approx(std, rel=1e-9)
    assert r.visc[-1].data == pytest.approx(visc, rel=1e-9)
    assert r.bias[-1].data == 0.0


def test_a_lab_result_moves_the_bias_by_its_sample_window(rig):
    proc, r = rig
    for _ in range(5):
        r.tick()
    mi, _, _ = _expected(2.0, 30.0)
    start, end = r.t - 4.0, r.t - 1.0
    r.send_lab([start, end, mi * math.exp(0.2), float('nan')])   # gain 0.5: bias 0.1
    r.client.wait_until(lambda: (r.tick(), r.bias[-1].data)[1] != 0.0, 20.0,
                        what='bias update')
    assert r.bias[-1].data == pytest.approx(0.1, abs=1e-9)
    mi_b, std_b, visc_b = _expected(2.0, 30.0, bias=0.1)
    assert r.mi[-1].data == pytest.approx(mi_b, rel=1e-9)
    assert r.visc[-1].data == pytest.approx(visc_b, rel=1e-9)
    # an outlier and a window before the node's history are rejected with reasons
    r.send_lab([r.t - 3.0, r.t - 1.0, mi * 3.0, float('nan')])
    r.send_lab([10.0, 60.0, mi, float('nan')])
    n0 = len(r.diags)

    def rejected():
        r.tick()
        st, values = r.diag(n0)
        return st is not None and values.get('lab_rejected') == '2'
    r.client.wait_until(rejected, 30.0, what='two rejections in the diagnostics')
    st, values = r.diag(n0)
    assert values['lab_applied'] == '1'
    assert values['lab_rejected_outlier'] == '1' and values['lab_rejected_too_old'] == '1'
    assert 'older than the estimate history' in values['last_rejection']
    assert float(values['bias_ln']) == pytest.approx(0.1, abs=1e-6)
    assert r.bias[-1].data == pytest.approx(0.1, abs=1e-9)


def test_reset_bias_service(rig):
    from std_srvs.srv import Trigger
    proc, r = rig
    res = r.client.call(Trigger, f'{FQN}/reset_bias', Trigger.Request())
    assert res.success and res.message == 'bias +0.1 -> 0 (ln units)', res.message
    r.tick()
    assert r.bias[-1].data == 0.0
    assert r.mi[-1].data == pytest.approx(_expected(2.0, 30.0)[0], rel=1e-9)


def test_a_stale_input_holds_the_estimate_with_a_warning(rig):
    proc, r = rig
    r.tick()
    held = r.mi[-1].data
    std0 = r.std[-1].data
    statuses = [r.tick(skip=('tm',)) for _ in range(5)]
    assert statuses[-1].startswith('hold: melt_temperature: stale ('), statuses
    assert r.mi[-1].data == held and r.std[-1].data > std0
    n0 = len(r.diags)

    def warned():
        r.tick(skip=('tm',))
        st, _ = r.diag(n0)
        return st is not None and st.level == bytes([1])
    r.client.wait_until(warned, 30.0, what='WARN diagnostics on hold')
    st, values = r.diag(n0)
    assert st.message.startswith('hold: melt_temperature: stale')
    assert values['status'] == st.message
    assert r.tick() == 'ok'
    r.values['tm'] = float('nan')
    assert r.tick() == 'hold: melt_temperature: NaN'
    r.values['tm'] = 213.0
    assert r.tick() == 'ok'


def test_parameters_are_described_and_checked_with_reasons(rig):
    proc, r = rig
    c = r.client
    desc = c.describe_parameters(FQN, ['bias_gain', 'history_s', 'ts_s'])
    rng = desc[0].floating_point_range[0]
    assert (rng.from_value, rng.to_value) == (0.0, 1.0)
    assert desc[1].read_only and desc[2].read_only
    bad = c.set_parameters(FQN, {'bias_gain': 1.5})[0]
    assert not bad.successful and 'out of range' in bad.reason
    bad = c.set_parameters(FQN, {'history_s': 600.0})[0]
    assert not bad.successful and 'read-only' in bad.reason
    bad = c.set_parameters(FQN, {'tm_plausible_min': 400.0})[0]
    assert not bad.successful and 'plausible band of melt_temperature: need min < max' in \
        bad.reason
    assert c.set_parameters(FQN, {'tm_plausible_max': 212.0})[0].successful
    assert r.tick().startswith('hold: melt_temperature: implausible (213 degC outside')
    assert c.set_parameters(FQN, {'tm_plausible_max': 350.0})[0].successful
    assert r.tick() == 'ok'


def test_a_soft_sensor_file_for_another_process_model_is_refused(domain, tmp_path):
    d = soft_sensor_to_dict(_model(process='thesis_ch6_coupled'))
    path = tmp_path / 'coupled.yaml'
    path.write_text(yaml.safe_dump(d))
    t0 = time.monotonic()
    with NodeSubprocess('tse_mpc.soft_sensor_node', domain, namespace='/ss_bad', params={
            'soft_sensor_file': str(path), 'model_file': 'thesis_ch6'}) as node:
        code = node.wait(30.0)
    out = node.output()
    assert code == 2, out
    lines = [line for line in out.splitlines() if 'configuration error' in line]
    assert len(lines) == 1 and "is 'thesis_ch6', but the soft sensor 'node_test' was " \
        "fitted with 'thesis_ch6_coupled'" in lines[0], out
    print(f'refused in {time.monotonic() - t0:.1f} s')
