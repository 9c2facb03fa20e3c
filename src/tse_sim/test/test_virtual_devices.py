"""Virtual PLC + virtual feeder around the plant core, read through the bridges' links (no ROS).

"virtual devices + bridges yields the same topics as the direct simulator": every value the
links deliver is the plant's own measurement of that step, up to the PLC tag's raw type
(Int16 tenths, Float) and the feeder's float32 registers.
"""
from __future__ import annotations

import bisect
import math
import threading
import time

import numpy as np
import pytest

from tse_bringup.testing.ros_processes import wait_until
from tse_drivers.feeder_link import FeederLink, FeederLinkSettings
from tse_drivers.interface import MEASUREMENT_TOPICS
from tse_drivers.plc_link import PlcLink, PlcLinkSettings
from tse_drivers.register_server import RegisterServerSettings
from tse_drivers.registers import load_register_map
from tse_drivers.rtu_timing import SerialLine
from tse_drivers.tag_server import TagServerSettings, free_tcp_port
from tse_drivers.tag_table import load_tag_table
from tse_sim.events import DriveFault
from tse_sim.profile import TOPICS
from tse_sim.virtual_devices import StepRecord, VirtualDevices, VirtualDevicesSettings
from tse_sim.virtual_feeder import VirtualFeeder
from tse_sim.virtual_plc import VirtualPlc
from tse_sim.virtual_serial import PtyPair

SPEED_CMD = 'drive/screw_speed/command'
FEED_CMD = 'feeder/feed_rate/command'


def wait_for(predicate, timeout_s: float, what: str = 'condition') -> float:
    return wait_until(predicate, timeout_s, what=what)


class Recorder:
    """Thread-safe list of whatever the links or the devices hand over."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items = []

    def __call__(self, item) -> None:
        with self.lock:
            self.items.append(item)

    def snapshot(self) -> list:
        with self.lock:
            return list(self.items)

    def of(self, topic: str) -> list:
        return [s for s in self.snapshot() if s.topic == topic]


def test_interface_table_is_the_simulators_and_every_topic_has_one_device():
    assert TOPICS == MEASUREMENT_TOPICS
    plc = set(load_tag_table().topics)
    feeder = {f.topic for f in load_register_map().topic_fields}
    assert not plc & feeder
    assert sorted(plc | feeder) == sorted(TOPICS)


@pytest.fixture(scope='module')
def rig():
    """Virtual devices (PLC + Modbus TCP) with a PLC link and a feeder link attached."""
    steps = Recorder()
    vd = VirtualDevices(VirtualDevicesSettings(
        seed=3, opcua=TagServerSettings(port=free_tcp_port()),
        modbus=(RegisterServerSettings(port=free_tcp_port()),)), on_step=steps)
    vd.start()
    plc_rec, feed_rec = Recorder(), Recorder()
    plc = PlcLink(vd.table, PlcLinkSettings(url=vd.plc.url), on_sample=plc_rec)
    feeder = FeederLink(vd.rmap, FeederLinkSettings(port=vd.feeder.servers[0].settings.port,
                                                    timeout_s=0.1), on_sample=feed_rec)
    plc.start()
    feeder.start()
    try:
        yield vd, steps, plc, plc_rec, feeder, feed_rec
    finally:
        plc.stop()
        feeder.stop()
        vd.stop()


def _record_at(records: list[StepRecord], t: float) -> int:
    times = [r.wall_time for r in records]
    return bisect.bisect_right(times, t) - 1


def test_bridged_values_are_the_plants_own_measurements(rig):
    vd, steps, plc, plc_rec, feeder, feed_rec = rig
    wait_for(lambda: len(plc_rec.of('die/melt_temperature')) >= 20
             and len(feed_rec.of('feeder/feed_rate')) >= 20, 15, 'samples')
    records = steps.snapshot()
    table = vd.table
    tol = {t.topic: (0.5 * t.scale.scale + 1e-9 if t.data_type.startswith(('Int', 'UInt'))
                     else 1e-6 * 5000 if t.data_type == 'Float' else 1e-9) for t in table.tags}
    checked = 0
    for s in plc_rec.snapshot():
        k = _record_at(records, s.source_time)
        if k < 1:
            continue
        plant = records[k].topics[s.topic]
        assert plant is not None and math.isfinite(plant)
        assert abs(s.value - plant) <= tol[s.topic], (s.topic, s.value, plant)
        checked += 1
    assert checked > 200
    for s in feed_rec.snapshot():
        k = _record_at(records, s.received_wall)
        if k < 1:
            continue
        candidates = [records[i].topics['feeder/feed_rate'] for i in (k - 1, k)
                      if records[i].topics['feeder/feed_rate'] is not None]
        assert min(abs(s.value - c) for c in candidates) <= 1e-6 * abs(s.value) + 1e-9
    # Every topic of the interface table came through one of the bridges.
    got = {s.topic for s in plc_rec.snapshot()} | {s.topic for s in feed_rec.snapshot()}
    assert got == set(TOPICS)


def test_bridged_commands_reach_the_plant_within_the_rate_limits(rig):
    vd, steps, plc, plc_rec, feeder, feed_rec = rig
    wait_for(lambda: plc.snapshot()['commands'][SPEED_CMD]['output'] is not None
             and feeder.snapshot()['command']['output'] is not None, 20, 'synced')
    n0 = len(steps.snapshot())
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.2:
        plc.command(SPEED_CMD, 145.0)
        feeder.command(FEED_CMD, 6.5)
        time.sleep(0.05)
    recs = steps.snapshot()[n0:]
    speed = np.array([r.applied.screw_speed_rpm for r in recs])
    feed = np.array([r.applied.feed_rate_kg_h for r in recs])
    # The first recorded step may come after the ramp began (a loaded machine delays it), but
    # never more than a few 0.1 s worth of the 10 rpm/s ramp from the synced 139 rpm.
    assert 139.0 - 1e-6 <= speed[0] <= 139.0 + 10.0 * 0.4 and speed[-1] == pytest.approx(145.0)
    assert feed[-1] == pytest.approx(6.5, abs=1e-6)
    wall = np.array([r.wall_time for r in recs])
    # Between plant steps at most the guard's rate (10 rpm/s, 0.5 kg/h/s) over the wall time
    # between them, plus one capped step of 0.2 s (the guard and the plant run on their own
    # clocks); a step of the actuator would break this.
    dt = np.diff(wall)
    assert np.all(np.abs(np.diff(speed)) <= 10.0 * (dt + 0.2) + 1e-6)
    assert np.all(np.abs(np.diff(feed)) <= 0.5 * (dt + 0.2) + 1e-6)


def test_plc_faults_from_the_device_are_refused_by_the_bridge(rig):
    vd, steps, plc, plc_rec, feeder, feed_rec = rig
    topics = ('die/melt_pressure', 'barrel/zone2/temperature')
    for mode, counter in (('nan', 'dropped_nan'), ('out_of_range', 'dropped_out_of_range'),
                          ('bad_status', 'dropped_bad_status')):
        before = plc.counters.get(counter)
        vd.set_opcua_fault(mode, topics, count=5)
        wait_for(lambda: vd.plc.fault == 'none', 3, f'{mode} over')
        wait_for(lambda: plc.counters.get(counter) >= before + 5, 3, counter)
    values = [s.value for t in topics for s in plc_rec.of(t)]
    assert all(math.isfinite(v) and v < 1000.0 for v in values)
    with pytest.raises(ValueError, match='not tags of the PLC'):
        vd.set_opcua_fault('nan', ['feeder/feed_rate'])
    with pytest.raises(ValueError, match='not one of'):
        vd.set_opcua_fault('garbage')


def test_freeze_makes_a_topic_stale_and_the_drive_trip_raises_the_interlock(rig):
    vd, steps, plc, plc_rec, feeder, feed_rec = rig
    vd.set_opcua_fault('freeze', ['drive/torque'])
    try:
        wait_for(lambda: plc.snapshot()['channels']['drive/torque']['stale'], 3, 'stale')
        assert not plc.snapshot()['channels']['die/melt_temperature']['stale']
    finally:
        vd.set_opcua_fault('none')
    wait_for(lambda: not plc.snapshot()['channels']['drive/torque']['stale'], 3, 'fresh')
    vd.inject(DriveFault('trip'))
    try:
        wait_for(lambda: feeder.snapshot()['bits'].get('alarms', {}).get('interlock'), 3,
                 'interlock alarm')
        assert feeder.snapshot()['bits']['status']['alarm']
    finally:
        vd.inject(DriveFault('clear'))
    wait_for(lambda: not feeder.snapshot()['bits']['alarms']['interlock'], 3, 'alarm gone')


def test_opcua_server_stop_and_start_while_the_plant_runs(rig):
    vd, steps, plc, plc_rec, feeder, feed_rec = rig
    vd.stop_opcua()
    t_sim = vd.last.sim_time_s
    wait_for(lambda: plc.snapshot()['connection']['state'] != 'connected', 3, 'loss')
    time.sleep(0.5)
    assert vd.last.sim_time_s > t_sim, 'the plant keeps running'
    n = len(plc_rec.of('die/melt_temperature'))
    vd.start_opcua()
    t0 = time.monotonic()
    wait_for(lambda: len(plc_rec.of('die/melt_temperature')) > n + 2, 5, 'data again')
    assert time.monotonic() - t0 < 5.0
    assert plc.snapshot()['connection']['outages'] >= 1
    assert vd.snapshot()['opcua'].startswith('up')


def test_real_time_factor_runs_sim_time_faster():
    vd = VirtualDevices(VirtualDevicesSettings(real_time_factor=5.0, noise=False))
    vd.start()
    try:
        wait_for(lambda: vd.last is not None, 3, 'first step')
        t_sim0, t0 = vd.last.sim_time_s, time.monotonic()
        time.sleep(1.0)
        ratio = (vd.last.sim_time_s - t_sim0) / (time.monotonic() - t0)
        assert ratio == pytest.approx(5.0, rel=0.2)
        assert vd.snapshot()['opcua'] == 'off' and vd.snapshot()['modbus'] == 'off'
    finally:
        vd.stop()
    with pytest.raises(ValueError, match='real_time_factor'):
        VirtualDevicesSettings(real_time_factor=0.0)


def test_feeder_over_rtu_on_a_socat_pty_pair():
    with PtyPair() as pty:
        vd = VirtualDevices(VirtualDevicesSettings(noise=False, modbus=(
            RegisterServerSettings(transport='rtu', serial_port=pty.device_end,
                                   baudrate=38400, parity='N', stopbits=2),)))
        vd.start()
        rec = Recorder()
        link = FeederLink(vd.rmap, FeederLinkSettings(
            transport='rtu', serial_port=pty.bridge_end,
            line=SerialLine(baudrate=38400, parity='N', stopbits=2), timeout_s=0.05),
            on_sample=rec)
        link.start()
        try:
            wait_for(lambda: len(rec.snapshot()) >= 5, 20, 'RTU samples')
            assert rec.snapshot()[-1].value == pytest.approx(6.0, abs=0.05)
            vd.set_modbus_fault('crc', count=3)
            wait_for(lambda: link.counters.get('crc_errors') >= 3, 3, 'CRC errors')
            with pytest.raises(ValueError, match='not one of'):
                vd.set_modbus_fault('smoke')
        finally:
            link.stop()
            vd.stop()
    assert not pty.alive()


def test_virtual_feeder_status_words_without_a_network():
    rmap = load_register_map()
    f = VirtualFeeder(rmap, [RegisterServerSettings(port=free_tcp_port())], 6.0,
                      deviation_kg_h=0.5, deviation_time_s=2.0)
    srv = f.servers[0]
    f.update(6.0, False, 0.0)
    assert srv.get_field('status') == {'running': True, 'remote': True, 'alarm': False,
                                       'gravimetric': True}
    assert srv.get_field('motor_speed') == pytest.approx(30.0)   # 6 of 20 kg/h
    f.update(4.0, False, 1.0)                 # 2 kg/h off the set-point ...
    assert not srv.get_field('alarms')['deviation']
    f.update(4.0, False, 3.5)                 # ... for 2.5 s: deviation alarm
    assert srv.get_field('alarms')['deviation'] and srv.get_field('status')['alarm']
    f.update(None, True, 4.0)                 # dropout + drive trip
    assert math.isnan(srv.get_field('actual_feed_rate'))
    assert srv.get_field('alarms')['interlock'] and not srv.get_field('status')['running']
    with pytest.raises(ValueError, match='applies to no transport'):
        f.set_fault('crc')


def test_virtual_plc_fault_settings_are_checked():
    plc = VirtualPlc(load_tag_table(), TagServerSettings(port=free_tcp_port()))
    with pytest.raises(ValueError, match='count must be >= 0'):
        plc.set_fault('nan', count=-1)
    plc.set_fault('freeze', ['drive/torque'], count=2)
    assert plc.fault == 'freeze'
    plc._take_fault()
    plc._take_fault()
    assert plc.fault == 'none', 'a counted fault ends by itself'
