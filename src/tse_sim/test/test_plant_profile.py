"""Plant profiles: packaged files, overrides, and errors that name the key."""
from __future__ import annotations

import importlib.resources
import math

import pytest
import yaml

from tse_sim.plant import Commands, ExtruderPlant, Measurements, measurement_topics
from tse_sim.profile import (TOPICS, PlantProfile, ProfileError, available_profiles,
                             load_profile)


def test_packaged_profiles_hold_the_thesis_numbers():
    assert {'thesis_ch6', 'thesis_ch7'} <= set(available_profiles())
    p = load_profile()
    assert p.name == 'thesis_ch6'
    n = p.nominal
    assert (n.screw_speed_rpm, n.feed_rate_kg_h, n.barrel_temperature_c,
            n.die_melt_temperature_c, n.die_melt_pressure_psi) == (140.0, 6.0, 210.0, 211.0, 350.0)
    assert p.melt_temperature.speed.transform.exponent == 1.8
    assert p.melt_pressure.speed.transform.exponent == -0.2
    assert (p.melt_temperature.feed.delay_s, p.melt_pressure.feed.delay_s) == (56.0, 24.0)
    assert p.drive.trip_fraction * p.drive.rated_torque_nm == pytest.approx(188.6)


def test_ch7_extends_ch6():
    p6, p7 = load_profile('thesis_ch6'), load_profile('thesis_ch7')
    assert p7.melt_temperature.kind == 'multimodel'
    mm = p7.melt_temperature.multimodel
    assert mm.centres_rpm == (110.0, 130.0, 150.0)
    assert mm.operating_points_c == (209.0, 209.5, 211.0)
    assert [round(k, 3) for k in mm.gains] == [0.135, 0.128, 0.115]
    assert [round(t, 1) for t in mm.time_constants_s] == [48.2, 46.7, 55.9]
    assert p7.melt_pressure == p6.melt_pressure
    assert p7.melt_temperature.feed == p6.melt_temperature.feed
    assert p7.drive == p6.drive and p7.noise == p6.noise


def test_overrides_with_dotted_and_nested_keys():
    p = load_profile('thesis_ch6', {'drive.speed_offset_rpm': 0.5,
                                    'noise': {'drift': {'melt_temperature_c_per_h': -1.0}}})
    assert p.drive.speed_offset_rpm == 0.5
    assert p.noise.drift.melt_temperature_c_per_h == -1.0
    assert p.noise.drift.enabled is True                  # siblings kept
    q = p.with_overrides({'noise.enabled': False})
    assert q.noise.enabled is False and q.drive.speed_offset_rpm == 0.5
    assert isinstance(q, PlantProfile)


@pytest.mark.parametrize('overrides, match', [
    ({'drive.rate_limit_rpm_s': -1.0}, r"key 'drive\.rate_limit_rpm_s': must be > 0"),
    ({'drive.rate_limt': 1.0}, r"key 'drive\.rate_limt': unknown key"),
    ({'drive.speed_range_rpm': [300.0, 0.0]}, r"key 'drive\.speed_range_rpm': must be \[low"),
    ({'feeder.time_constant_s': 'slow'}, r"key 'feeder\.time_constant_s': must be a number"),
    ({'feeder.interlock_with_drive': 1}, r"'feeder\.interlock_with_drive': must be true or"),
    ({'melt_pressure.feed.den': [1.0, 'x', 0.1]},
     r"key 'melt_pressure\.feed\.den\[1\]': must be a number"),
    ({'melt_pressure.feed.den': [1.0, 0.2, 0.0]},
     r"key 'melt_pressure\.feed\.den': must not have a root at s = 0"),
    ({'melt_temperature.kind': 'neural'}, r"key 'melt_temperature\.kind'"),
    ({'melt_temperature.kind': 'multimodel'}, r"key 'melt_temperature\.multimodel': is req"),
    ({'barrel.setpoints_c': [210.0, 210.0]}, r"key 'barrel\.setpoints_c': must have 5"),
    ({'noise.white_std': {'die/viscosity': 1.0}},
     r"key 'noise\.white_std\.die/viscosity': unknown topic"),
    ({'schema': 'tse-plant/0'}, r"key 'schema': must be 'tse-plant/1'"),
    ({'model_speed_range_rpm': [0.0, 300.0]}, r"key 'model_speed_range_rpm': low end"),
    ({'events.polypropylene.transport_delay_s': 120.0},
     r"key 'events\.polypropylene\.transport_delay_s': must be < residence"),
])
def test_bad_values_are_reported_with_their_key(overrides, match):
    with pytest.raises(ProfileError, match=match):
        load_profile('thesis_ch6', overrides)


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def test_missing_key_in_a_file_is_named(tmp_path):
    text = importlib.resources.files('tse_sim').joinpath('profiles/thesis_ch6.yaml').read_text()
    raw = yaml.safe_load(text)
    del raw['torque']['nominal_nm']
    path = _write(tmp_path, 'broken.yaml', raw)
    with pytest.raises(ProfileError, match=r"broken\.yaml.*key 'torque\.nominal_nm': missing"):
        load_profile(path)


def test_file_level_errors(tmp_path):
    with pytest.raises(ProfileError, match="no such packaged profile"):
        load_profile('thesis_ch99')
    with pytest.raises(ProfileError, match='cannot read'):
        load_profile(tmp_path / 'nope.yaml')
    with pytest.raises(ProfileError, match='invalid YAML'):
        load_profile(_write(tmp_path, 'bad.yaml', 'a: [1, 2\n'))
    with pytest.raises(ProfileError, match='top level must be a mapping'):
        load_profile(_write(tmp_path, 'list.yaml', '- 1\n'))
    _write(tmp_path, 'a.yaml', {'extends': 'b.yaml', 'name': 'a'})
    _write(tmp_path, 'b.yaml', {'extends': 'a.yaml', 'name': 'b'})
    with pytest.raises(ProfileError, match="key 'extends': cycle"):
        load_profile(tmp_path / 'a.yaml')


def test_a_file_can_extend_a_packaged_profile(tmp_path):
    path = _write(tmp_path, 'mine.yaml', {'extends': 'thesis_ch6', 'name': 'mine',
                                          'drive': {'speed_offset_rpm': 0.0}})
    p = load_profile(path)
    assert p.name == 'mine' and p.drive.speed_offset_rpm == 0.0
    assert p.drive.rate_limit_rpm_s == 10.0


def test_plant_constructor_checks(ch6):
    with pytest.raises(ValueError, match=r"g12\.delay_s = 56\.0 s is not an integer multiple"):
        ExtruderPlant(ch6, dt_s=0.15)
    with pytest.raises(ValueError, match='dt_s must be in'):
        ExtruderPlant(ch6, dt_s=0.0)
    with pytest.raises(ValueError, match='seed must be'):
        ExtruderPlant(ch6, seed=-1)
    with pytest.raises(TypeError, match='profile must be a PlantProfile'):
        ExtruderPlant({'name': 'thesis_ch6'})  # type: ignore[arg-type]


def test_other_steps_keep_dead_times_in_seconds(ch6, sim):
    for dt in (0.05, 0.2):
        plant = ExtruderPlant(ch6, noise=False, dt_s=dt)
        ys = sim.run(plant, Commands(139.0, 8.0), 30.0)
        p = {round(y.time_s, 6): y.die_melt_pressure_psi for y in ys}
        assert p[24.0] == 350.0 and p[round(24.0 + dt, 6)] != 350.0


def test_measurement_topics_cover_the_common_topic_names():
    m = Measurements(1.0, 211.0, 350.0, 207.0, 200.0, 190.0, 140.0, 65.0, 6.0,
                     (210.0, 210.1, 210.2, None, math.nan), False)
    d = measurement_topics(m)
    assert tuple(d) == TOPICS
    assert d['barrel/zone3/temperature'] == 210.2 and d['barrel/zone4/temperature'] is None
    assert d['drive/torque'] == 65.0 and d['zone_b/melt_pressure'] == 190.0
