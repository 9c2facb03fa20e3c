"""Model file schema tse-model/1: shipped thesis model, round trip, transforms, errors."""
import copy

import numpy as np
import pytest
import yaml

from tse_mpc.model_file import (ChannelSpec, InputSpec, ModelFileError, ModelSpec, OutputSpec,
                                Transform, load_model_file, model_from_dict, model_to_dict,
                                save_model_file)


@pytest.fixture(scope='module')
def thesis():
    return load_model_file('thesis_ch6')


def test_shipped_thesis_model_is_eq_6_5_to_6_8(thesis):
    assert thesis.name == 'thesis_ch6'
    assert thesis.ts == 1.0
    assert thesis.input_names == ('screw_speed', 'feed_rate')
    assert thesis.output_names == ('melt_temperature', 'melt_pressure')
    np.testing.assert_allclose(thesis.input_nominal(), [140.0, 6.0])
    np.testing.assert_allclose(thesis.output_nominal(), [211.0, 350.0])
    assert thesis.inputs[0].transform == Transform('power', 1.8)
    assert thesis.inputs[1].transform == Transform('identity')
    g11 = thesis.channel('melt_temperature', 'screw_speed')
    g12 = thesis.channel('melt_temperature', 'feed_rate')
    g22 = thesis.channel('melt_pressure', 'feed_rate')
    assert thesis.channel('melt_pressure', 'screw_speed') is None   # G = [[g11, g12], [0, g22]]
    assert (g11.num, g11.den, g11.delay_s) == ((-6.972e-6, 4.367e-6), (1.0, 0.1586, 0.003288),
                                               0.0)
    assert (g12.num, g12.den, g12.delay_s) == ((-1.7e-4, 9.7e-4), (1.0, 0.265, 0.002571), 56.0)
    assert (g22.num, g22.den, g22.delay_s) == ((-0.2341, 0.6405), (1.0, 0.2116, 0.01437), 24.0)


def test_load_by_path_equals_load_by_name(thesis):
    from tse_mpc.model_file import models_dir
    assert load_model_file(models_dir() / 'thesis_ch6.yaml') == thesis


def _rich_spec() -> ModelSpec:
    discrete = ChannelSpec('melt_pressure', 'feed_rate', 'discrete', (0.0, 0.0879, 0.488),
                           (1.0, -1.796, 0.809), delay_s=24.0, ts=1.0,
                           noise={'C': (1.0, -0.15), 'D': (1.0, -1.796, 0.809)},
                           std={'num': (0.0, 0.058, 0.065), 'den': (0.0, 0.009, 0.008)},
                           fit_percent=93.0)
    cont = ChannelSpec('melt_temperature', 'screw_speed', 'continuous', (-6.972e-6, 4.367e-6),
                       (1.0, 0.1586, 0.003288))
    return ModelSpec('ident_test', 1.0,
                     (InputSpec('screw_speed', 'rpm', 140.0, Transform('power', 1.8)),
                      InputSpec('feed_rate', 'kg/h', 6.0)),
                     (OutputSpec('melt_temperature', 'degC', 211.0),
                      OutputSpec('melt_pressure', 'psi', 350.0)),
                     (cont, discrete), description='round trip',
                     provenance={'tool': 'tse_ident', 'bag': 'run_01', 'date': '2024-01-01'})


def test_save_load_round_trip_keeps_everything(tmp_path):
    spec = _rich_spec()
    path = save_model_file(spec, tmp_path / 'm.yaml')
    back = load_model_file(path)
    assert back == spec
    raw = yaml.safe_load(path.read_text())
    assert raw['schema'] == 'tse-model/1'
    assert raw['channels'][1]['noise'] == {'C': [1.0, -0.15], 'D': [1.0, -1.796, 0.809]}
    assert model_from_dict(model_to_dict(spec)) == spec


def test_save_keeps_full_float_precision(tmp_path):
    spec = _rich_spec()
    value = 0.1 + 0.2   # 0.30000000000000004
    spec = ModelSpec(spec.name, spec.ts, spec.inputs, spec.outputs,
                     (ChannelSpec('melt_temperature', 'screw_speed', 'continuous', (value,),
                                  (1.0, value)),
                      spec.channels[1]))
    back = load_model_file(save_model_file(spec, tmp_path / 'p.yaml'))
    assert back.channels[0].num[0] == value


@pytest.mark.parametrize('exponent', [1.8, -0.2, 0.5])
def test_power_transform_inverse_and_derivative(exponent):
    t = Transform('power', exponent)
    n = np.array([110.0, 140.0, 170.0])
    np.testing.assert_allclose(t.apply(n), n ** exponent, rtol=1e-15)
    np.testing.assert_allclose(t.inverse(t.apply(n)), n, rtol=1e-12)
    h = 1e-4
    fd = (t.apply(n + h) - t.apply(n - h)) / (2 * h)
    np.testing.assert_allclose(t.derivative(n), fd, rtol=1e-7)
    assert t.increasing == (exponent > 0)


def test_transform_domain_and_nan():
    t = Transform('power', 1.8)
    with pytest.raises(ValueError, match='power transform needs values > 0'):
        t.apply(-1.0)
    assert np.isnan(t.apply(np.nan))
    assert Transform().apply(-3.0) == -3.0


def test_input_spec_deviation_is_zero_at_nominal_and_invertible():
    spec = InputSpec('screw_speed', 'rpm', 140.0, Transform('power', 1.8))
    assert spec.to_model(140.0) == 0.0
    assert spec.to_model(150.0) == pytest.approx(150.0 ** 1.8 - 140.0 ** 1.8, rel=1e-14)
    assert spec.from_model(spec.to_model(123.4)) == pytest.approx(123.4, rel=1e-12)


def _base_dict():
    return model_to_dict(_rich_spec())


def _mutate(path, value):
    data = _base_dict()
    target = data
    for key in path[:-1]:
        target = target[key]
    if value is KeyError:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return data


@pytest.mark.parametrize('path, value, match', [
    (('schema',), 'tse-model/2', r'^schema: expected'),
    (('ts',), 0.0, r'^ts: must be > 0'),
    (('ts',), 'fast', r'^ts: expected a number'),
    (('name',), KeyError, r'name: missing'),
    (('chanels',), [], r"unknown key\(s\) \['chanels'\]"),
    (('inputs', 0, 'nominal'), float('nan'), r'inputs\[0\]\.inputs\[screw_speed\]\.nominal: '
                                             r'must be finite'),
    (('inputs', 0, 'transform'), {'kind': 'log'}, r'inputs\[0\]\.transform\.kind'),
    (('inputs', 0, 'transform'), {'kind': 'power', 'exponent': 0.0},
     r'inputs\[0\]\.transform\.exponent: must be non-zero'),
    (('inputs', 1, 'name'), 'screw_speed', r"inputs: duplicate name\(s\) \['screw_speed'\]"),
    (('outputs', 0, 'unit'), KeyError, r'outputs\[0\]\.unit: missing'),
    (('channels', 0, 'den'), [0.0, 1.0], r'channels\[0\]\..*\.den: leading coefficient'),
    (('channels', 0, 'num'), [1.0, 2.0, 3.0, 4.0], r'channels\[0\]\..*\.num: improper'),
    (('channels', 0, 'num'), [0.0, 0.0], r'channels\[0\]\..*\.num: all coefficients are zero'),
    (('channels', 0, 'num'), [], r'channels\[0\]\..*\.num: must not be empty'),
    (('channels', 1, 'ts'), KeyError, r'channels\[1\]\..*\.ts: discrete channels need'),
    (('channels', 0, 'ts'), 1.0, r'channels\[0\]\..*\.ts: only discrete channels'),
    (('channels', 1, 'delay_s'), -1.0, r'channels\[1\]\..*\.delay_s: must be >= 0'),
    (('channels', 1, 'form'), 'sampled', r'channels\[1\]\..*\.form: must be one of'),
    (('channels', 1, 'output'), 'melt_index', r"channels\[1\]\.output: 'melt_index' is not"),
    (('channels', 1, 'noise'), {'C': [1.0], 'E': [1.0]}, r"noise: unknown key\(s\) \['E'\]"),
    (('channels', 1, 'nk'), 25, r"channels\[1\]: unknown key\(s\) \['nk'\]"),
])
def test_schema_violations_name_the_key(path, value, match):
    with pytest.raises(ModelFileError, match=match):
        model_from_dict(_mutate(path, value))


def test_duplicate_or_missing_channels_are_rejected():
    data = _base_dict()
    data['channels'].append(dict(data['channels'][0]))
    with pytest.raises(ModelFileError, match=r'channels\[2\]: duplicate channel '
                                             r'melt_temperature<-screw_speed'):
        model_from_dict(data)
    data = _base_dict()
    data['channels'] = data['channels'][:1]
    with pytest.raises(ModelFileError, match="output 'melt_pressure' has no channel"):
        model_from_dict(data)
    data = _base_dict()
    data['inputs'].append({'name': 'barrel', 'unit': 'degC', 'nominal': 210.0})
    with pytest.raises(ModelFileError, match="input 'barrel' has no channel"):
        model_from_dict(data)


def test_file_errors_name_the_file(tmp_path):
    bad = tmp_path / 'bad.yaml'
    data = copy.deepcopy(_base_dict())
    data['ts'] = -1.0
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ModelFileError, match=r'bad\.yaml: ts: must be > 0'):
        load_model_file(bad)
    broken = tmp_path / 'broken.yaml'
    broken.write_text('schema: [unclosed\n')
    with pytest.raises(ModelFileError, match='not valid YAML'):
        load_model_file(broken)
    with pytest.raises(FileNotFoundError, match="'no_such_model' not found.*thesis_ch6"):
        load_model_file('no_such_model')
