"""Every run-time event has a visible, correct effect and is recorded."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_sim.events import (EVENT_KINDS, BulkDensityChange, DieBlockage, DriveFault,
                            EventSchedule, FeederFault, PolypropyleneAddition, SensorFault,
                            event_from_dict)
from tse_sim.plant import Commands, ExtruderPlant, measurement_topics

HOLD = Commands(139.0, 6.0)   # the nominal point (140 rpm actual with the +1 rpm offset)


def test_polypropylene_lowers_t_m_raises_p_m_then_washes_out(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    plant.inject(PolypropyleneAddition(magnitude=0.5, duration_s=20.0))
    ys = sim.run(plant, HOLD, 900.0)
    tm = sim.series(ys, 'die_melt_temperature_c') - 211.0
    pm = sim.series(ys, 'die_melt_pressure_psi') - 350.0
    t = sim.series(ys, 'time_s')
    # Nothing before the transport delay (30 s), then T_m down, P_m up.
    assert np.all(tm[t <= 30.0] == 0.0) and np.all(pm[t <= 30.0] == 0.0)
    assert tm.min() < -0.5 and pm.max() > 8.0
    assert np.all(tm <= 1e-12) and np.all(pm >= -1e-12)
    # The peak comes after the mean residence time of the material minus its spread.
    assert 40.0 < t[np.argmin(tm)] < 150.0
    # Expected area: fraction x duration x effect per fraction (unit-gain RTD).
    np.testing.assert_allclose(tm.sum() * 0.1, 0.5 * 20.0 * -15.0, rtol=0.01)
    np.testing.assert_allclose(pm.sum() * 0.1, 0.5 * 20.0 * 250.0, rtol=0.01)
    assert abs(tm[-1]) < 0.01 * abs(tm.min())     # washed out
    kinds = [(r.time_s, r.kind) for r in plant.events_log]
    assert (0.0, 'polypropylene') in kinds
    assert (20.0, 'event_end') in kinds


def test_bulk_density_change_is_an_unmeasured_feed_disturbance(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    plant.inject(BulkDensityChange(factor=1.2))
    ys = sim.run(plant, HOLD, 400.0)
    assert plant.delivered_feed_kg_h == pytest.approx(7.2)
    assert ys[-1].feed_rate_kg_h == pytest.approx(6.0)          # feeder still reports 6
    p = sim.series(ys, 'die_melt_pressure_psi')
    assert np.all(p[:240] == 350.0)                              # g22's 24 s dead time
    np.testing.assert_allclose(p[-1] - 350.0, 44.572 * 1.2, rtol=0.01)
    plant.inject(BulkDensityChange(1.0))
    plant.step()
    assert plant.delivered_feed_kg_h == pytest.approx(6.0)


def test_die_blockage_jumps_pressure_for_its_duration(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    plant.inject(DieBlockage(pressure_jump_psi=200.0, duration_s=30.0))
    ys = sim.run(plant, HOLD, 60.0)
    p = sim.series(ys, 'die_melt_pressure_psi')
    t = sim.series(ys, 'time_s')
    np.testing.assert_allclose(p[t == 5.0], 350.0 + 200.0 * (1 - math.exp(-5.0)), rtol=1e-9)
    assert p[t == 30.0] == pytest.approx(550.0, abs=1e-6)
    assert p[-1] - 350.0 < 200.0 * math.exp(-29.0) + 1e-9        # cleared after 30 s
    i = int(np.argmax(t == 30.0))
    assert ys[i].zone_a_melt_pressure_psi == pytest.approx(200.0 + 0.5 * 200.0, abs=0.5)
    assert ys[i].zone_b_melt_pressure_psi == pytest.approx(190.0 + 0.5 * 200.0, abs=0.5)
    assert ys[i].torque_nm == pytest.approx(65.0 + 0.05 * 200.0, abs=1e-3)
    assert [r.kind for r in plant.events_log][-2:] == ['die_blockage', 'event_end']
    plant.inject(DieBlockage(150.0))                               # permanent
    assert sim.run(plant, HOLD, 600.0)[-1].die_melt_pressure_psi == pytest.approx(500.0)
    plant.inject(DieBlockage(0.0))                                 # cleared
    assert sim.run(plant, HOLD, 60.0)[-1].die_melt_pressure_psi == pytest.approx(350.0)


def test_sensor_faults_stuck_nan_dropout_and_clear(ch6, sim):
    plant = ExtruderPlant(ch6, seed=2)        # noise on: a stuck value is visibly stuck
    last = sim.run(plant, HOLD, 1.0)[-1]
    plant.inject(SensorFault('die/melt_pressure', 'stuck', duration_s=2.0))
    plant.inject(SensorFault('barrel/zone4/temperature', 'nan'))
    plant.inject(SensorFault('drive/torque', 'dropout'))
    ys = sim.run(plant, None, 3.0)
    assert all(y.die_melt_pressure_psi == last.die_melt_pressure_psi for y in ys[:20])
    assert ys[20].die_melt_pressure_psi != last.die_melt_pressure_psi   # expired at 2 s
    assert len({y.die_melt_temperature_c for y in ys}) == len(ys)       # others still live
    assert all(math.isnan(y.barrel_zone_temperatures_c[3]) for y in ys)
    assert all(y.torque_nm is None for y in ys)
    topics = measurement_topics(ys[-1])
    assert topics['drive/torque'] is None and math.isnan(topics['barrel/zone4/temperature'])
    plant.inject(SensorFault('drive/torque', 'clear'))
    y = plant.step()
    assert y.torque_nm is not None and math.isnan(y.barrel_zone_temperatures_c[3])
    plant.inject(SensorFault('*', 'clear'))
    assert math.isfinite(plant.step().barrel_zone_temperatures_c[3])
    assert plant.counters['sensor_faults'] == 3
    ends = [r.detail for r in plant.events_log if r.kind == 'event_end']
    assert ends == [{'kind': 'sensor_fault', 'channel_topic': 'die/melt_pressure'}]


def test_feeder_stall_and_clear(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    plant.inject(FeederFault('stall'))
    ys = sim.run(plant, HOLD, 60.0)
    assert ys[-1].feed_rate_kg_h < 1e-3 and plant.delivered_feed_kg_h < 1e-3
    p = sim.series(ys, 'die_melt_pressure_psi')
    assert np.all(p[:240] == 350.0) and p[-1] < 300.0
    assert plant.counters['feeder_stalls'] == 1
    plant.inject(FeederFault('clear'))
    assert sim.run(plant, HOLD, 30.0)[-1].feed_rate_kg_h == pytest.approx(6.0, abs=1e-3)


def test_scheduled_events_take_effect_at_their_time(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    plant.inject(DieBlockage(100.0), at_s=5.0)
    plant.inject(DriveFault('trip'), at_s=2.0)
    ys = sim.run(plant, HOLD, 6.0)
    assert not ys[19].drive_tripped and ys[20].drive_tripped        # t = 2.0 vs 2.1
    assert ys[49].die_melt_pressure_psi == pytest.approx(
        ys[48].die_melt_pressure_psi, abs=0.5)                      # before 5.1 s no jump
    assert ys[50].die_melt_pressure_psi - ys[49].die_melt_pressure_psi > 5.0
    times = {r.kind: r.time_s for r in plant.events_log}
    assert times['drive_fault'] == 2.0 and times['die_blockage'] == 5.0


def test_clear_events_ends_everything(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    for ev in (DieBlockage(300.0), BulkDensityChange(0.8), FeederFault('stall'),
               SensorFault('die/melt_temperature', 'nan'), DriveFault('trip')):
        plant.inject(ev)
    plant.inject(DieBlockage(999.0), at_s=100.0)
    sim.run(plant, HOLD, 10.0)
    plant.clear_events()
    ys = sim.run(plant, HOLD, 900.0)
    assert not ys[-1].drive_tripped
    assert math.isfinite(ys[-1].die_melt_temperature_c)
    assert ys[-1].die_melt_pressure_psi == pytest.approx(350.0, abs=0.01)
    assert plant.delivered_feed_kg_h == pytest.approx(6.0)
    assert 'clear_all' in [r.kind for r in plant.events_log]


@pytest.mark.parametrize('kind, params, expected', [
    ('polypropylene', {'magnitude': 0.3, 'duration_s': 10.0}, PolypropyleneAddition(0.3, 10.0)),
    ('bulk_density', {'factor': 0.9}, BulkDensityChange(0.9)),
    ('die_blockage', {'pressure_jump_psi': 50.0, 'duration_s': 0.0}, DieBlockage(50.0, None)),
    ('die_blockage', {'pressure_jump_psi': 50, 'duration_s': 12}, DieBlockage(50.0, 12.0)),
    ('sensor_fault', {'channel_topic': 'zone_b/melt_pressure', 'mode': 'dropout'},
     SensorFault('zone_b/melt_pressure', 'dropout')),
    ('feeder_fault', {}, FeederFault('stall')),
    ('drive_fault', {'mode': 'clear'}, DriveFault('clear')),
])
def test_event_from_dict(kind, params, expected):
    assert event_from_dict(kind, params) == expected


@pytest.mark.parametrize('kind, params, match', [
    ('earthquake', {}, "unknown event kind 'earthquake'"),
    ('polypropylene', {'size': 1.0}, r"unknown field\(s\) \['size'\]"),
    ('polypropylene', {'magnitude': 2.0}, 'magnitude must be in'),
    ('polypropylene', {'magnitude': math.nan}, 'magnitude must be a finite number'),
    ('bulk_density', {'factor': 3.0}, 'factor must be in'),
    ('die_blockage', {'pressure_jump_psi': -1.0}, 'pressure_jump_psi'),
    ('sensor_fault', {'channel_topic': 'die/viscosity'}, 'channel_topic must be one of'),
    ('sensor_fault', {'mode': 'melted'}, 'mode must be one of'),
    ('feeder_fault', {'mode': 'trip'}, "'stall' or 'clear'"),
    ('drive_fault', {'mode': 'stall'}, "'trip' or 'clear'"),
])
def test_event_from_dict_errors(kind, params, match):
    with pytest.raises(ValueError, match=match):
        event_from_dict(kind, params)


def test_event_kinds_are_the_service_names():
    assert sorted(EVENT_KINDS) == ['bulk_density', 'die_blockage', 'drive_fault',
                                   'feeder_fault', 'polypropylene', 'sensor_fault']


def test_inject_rejects_non_events(ch6):
    plant = ExtruderPlant(ch6, noise=False)
    with pytest.raises(TypeError, match='event must be'):
        plant.inject({'kind': 'die_blockage'})  # type: ignore[arg-type]


def test_schedule_orders_events_and_is_stable():
    s = EventSchedule()
    s.add(5.0, DriveFault('trip'))
    s.add(1.0, FeederFault('stall'))
    s.add(5.0, DriveFault('clear'))
    assert s.pop_due(0.5) == []
    assert s.pop_due(1.0) == [FeederFault('stall')]
    assert s.pop_due(10.0) == [DriveFault('trip'), DriveFault('clear')]
    assert len(s) == 0
    with pytest.raises(ValueError, match='time_s'):
        s.add(math.inf, DriveFault('trip'))


def test_event_records_are_json_ready(ch6):
    import json
    plant = ExtruderPlant(ch6, noise=False)
    plant.inject(DieBlockage(10.0, 5.0))
    plant.step(Commands(math.nan, 6.0))
    text = json.dumps([r.to_dict() for r in plant.events_log])
    assert '"die_blockage"' in text and '"bad_command"' in text
