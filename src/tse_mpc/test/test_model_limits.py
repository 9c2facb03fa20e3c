"""Model file limits at load: sizes and stability (tse-model/1), and the multimodel loader."""
import copy

import pytest
import yaml

from tse_mpc.model_file import (ChannelSpec, InputSpec, ModelFileError, ModelSpec, OutputSpec,
                                Transform, load_model_file, model_from_dict, model_to_dict)
from tse_mpc.multimodel import MultimodelError, load_multimodel


def _rich_spec() -> ModelSpec:
    """A 2x2 spec with a discrete channel (as test_model_file's round-trip spec)."""
    discrete = ChannelSpec('melt_pressure', 'feed_rate', 'discrete', (0.0, 0.0879, 0.488),
                           (1.0, -1.796, 0.809), delay_s=24.0, ts=1.0)
    cont = ChannelSpec('melt_temperature', 'screw_speed', 'continuous', (-6.972e-6, 4.367e-6),
                       (1.0, 0.1586, 0.003288))
    return ModelSpec('limits_test', 1.0,
                     (InputSpec('screw_speed', 'rpm', 140.0, Transform('power', 1.8)),
                      InputSpec('feed_rate', 'kg/h', 6.0)),
                     (OutputSpec('melt_temperature', 'degC', 211.0),
                      OutputSpec('melt_pressure', 'psi', 350.0)),
                     (cont, discrete))


def _base_dict():
    return model_to_dict(_rich_spec())


def _doc() -> dict:
    from importlib.resources import files
    return yaml.safe_load((files('tse_mpc') / 'models' / 'thesis_ch7_local.yaml').read_text())


def _thesis_dict():
    return model_to_dict(load_model_file('thesis_ch6'))


@pytest.mark.parametrize('edit, match', [
    (lambda d: d['channels'][1].update(delay_s=1e6),
     r'channels\[1\] \(melt_temperature<-feed_rate\): dead time 1e\+06 s is 1e\+06 samples at '
     r'ts 1 s, more than the maximum 300 samples \(MAX_DELAY_SAMPLES\)'),
    (lambda d: d['channels'][1].update(delay_s=3000.0), r'3000 samples .*MAX_DELAY_SAMPLES'),
    (lambda d: d['channels'][1].update(delay_s=300.5), r'300\.5 samples .*MAX_DELAY_SAMPLES'),
    (lambda d: d.update(ts=1e-300), r'channels\[1\] .*samples at ts 1e-300 s'),
    (lambda d: d['channels'][0].update(den=[1.0] + [0.5] * 11),
     r'channels\[0\] \(melt_temperature<-screw_speed\): order 11 is more than the maximum 10 '
     r'\(MAX_ORDER\)'),
    (lambda d: (d['channels'][1].update(delay_s=250.0), d['channels'][2].update(delay_s=0.0),
                d['channels'][0].update(delay_s=200.0)),
     r'channels: the realisation at ts 1 s would have 456 states .*maximum 400 \(MAX_STATES\)'),
])
def test_model_too_large_is_refused_naming_channel_and_limit(edit, match):
    data = _thesis_dict()
    edit(data)
    with pytest.raises(ModelFileError, match=match):
        model_from_dict(data)


def test_size_limits_at_the_limit_load():
    data = _thesis_dict()
    data['channels'][1]['delay_s'] = 300.0
    assert model_from_dict(data).channel('melt_temperature', 'feed_rate').delay_s == 300.0


def test_size_is_checked_again_at_the_realisation_sample_time():
    from tse_mpc.lti_model import RealisationError, discretise
    with pytest.raises(RealisationError, match=r'model thesis_ch6: channels\[1\] .*dead time '
                                               r'56 s is 1120 samples at ts 0.05 s'):
        discretise(load_model_file('thesis_ch6'), 0.05)


def test_discrete_leading_zeros_count_as_dead_time():
    data = _base_dict()
    data['channels'][1]['num'] = [0.0] * 300 + [0.0879, 0.488]   # 299 samples + 24 s
    with pytest.raises(ModelFileError, match=r'channels\[1\] .*dead time 323 s'):
        model_from_dict(data)


@pytest.mark.parametrize('channel, den, match', [
    (2, [1.0, -0.2116, 0.01437], r'channels\[2\] \(melt_pressure<-feed_rate\): continuous '
                                 r'pole\(s\) \[0\.1058\+0\.0563592j, 0\.1058-0\.0563592j\] are '
                                 r'not stable \(Re\(s\) >= 0\).*allow_unstable: true'),
    (0, [1.0, 0.1586, 0.0], r'channels\[0\] .*continuous pole\(s\) \[0\] are not stable'),
    (1, [1.0, -1.796, 0.796], r'channels\[1\] \(melt_pressure<-feed_rate\): discrete '
                              r'pole\(s\) \[1\] are not stable \(\|z\| >= 1\)'),
    (1, [1.0, 1.2], r'discrete pole\(s\) \[-1\.2\]'),
])
def test_unstable_pole_is_refused_unless_the_file_allows_it(channel, den, match):
    data = _thesis_dict() if channel != 1 else _base_dict()
    data['channels'][channel]['den'] = den
    with pytest.raises(ModelFileError, match=match):
        model_from_dict(data)
    data['allow_unstable'] = True
    spec = model_from_dict(data)
    assert spec.allow_unstable
    assert model_to_dict(spec)['allow_unstable'] is True
    assert model_from_dict(model_to_dict(spec)) == spec


def test_allow_unstable_must_be_a_bool_and_is_not_written_when_false():
    data = _thesis_dict()
    assert 'allow_unstable' not in data
    data['allow_unstable'] = 'yes'
    with pytest.raises(ModelFileError, match=r'^allow_unstable: expected true or false'):
        model_from_dict(data)


def test_shipped_models_are_stable_and_small():
    from tse_mpc.model_file import models_dir
    for path in models_dir().glob('thesis_ch6*.yaml'):
        assert not load_model_file(path).allow_unstable


@pytest.mark.parametrize('edit, match', [
    (lambda d: d['regimes'][1]['armax'].update(beta=-1.05),
     r'regimes\[1\]: beta must be in \(-1, 0\): beta -1\.05 makes the local model unstable'),
    (lambda d: d.update(allow_unstable=True), r'allow_unstable: not supported'),
    (lambda d: d.update(regimes=[copy.deepcopy(d['regimes'][0]) for _ in range(17)]),
     r'regimes: 17 regimes, more than the maximum 16 \(MAX_REGIMES\)'),
    (lambda d: d['regimes'][0].update(range='wide'), r'regimes\[0\]: range must be'),
    (lambda d: d.update(scheduling='speed'), 'scheduling must be a mapping'),
])
def test_bad_multimodel_file_names_the_file_and_the_regime(tmp_path, edit, match):
    doc = copy.deepcopy(_doc())
    edit(doc)
    path = tmp_path / 'bad_multimodel.yaml'
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(MultimodelError, match=f'^{path}: {match}'):
        load_multimodel(path)


def test_invalid_yaml_multimodel_file_is_a_multimodel_error(tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('regimes: [unclosed\n')
    with pytest.raises(MultimodelError, match=f'^{path}: not valid YAML'):
        load_multimodel(path)
