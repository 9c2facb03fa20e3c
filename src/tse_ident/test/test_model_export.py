"""Model files: identified models -> tse-model/1 -> the MPC's realisation, no hand editing."""

import numpy as np
import pytest
from tse_mpc import model_file as mf
from tse_mpc.lti_model import discretise

from tse_ident.analysis import d2c
from tse_ident.model_export import (ExportEntry, build_model_spec, channel_spec,
                                    load_channel_model, write_model_file)
from tse_ident.pem import armax, simulate
from tse_ident.preprocess import Transform
from tse_ident.thesis_models import CASES


def _estimated_eq54():
    case = CASES['eq5.4']
    rng = np.random.default_rng(0)
    u = case.model_input(case.physical_input(rng))
    y = simulate(case.model, u, 0.5 * rng.standard_normal(u.size))
    return armax(y, u, 2, 2, 1, 25).replace(fit_percent=93.1)


def test_discrete_channel_layout():
    m = _estimated_eq54()
    ch = channel_spec(m, output='melt_pressure', input='feed_rate')
    assert ch.form == 'discrete' and ch.ts == 1.0
    assert ch.num[0] == 0.0 and len(ch.num) == 3          # one ZOH zero, rest as dead time
    assert ch.delay_s == 24.0
    np.testing.assert_allclose(ch.num[1:], m.B[25:])
    np.testing.assert_allclose(ch.den, m.A)
    np.testing.assert_allclose(ch.std['num'][1:], m.B_std[25:])
    np.testing.assert_allclose(ch.noise['C'], m.C)
    assert ch.fit_percent == 93.1


def test_written_file_loads_in_the_mpc_and_reproduces_the_model(tmp_path):
    tm = CASES['eq4.13'].model
    pm = _estimated_eq54()
    entries = [
        ExportEntry(tm, 'screw_speed', 'melt_temperature', 140.0, 211.0,
                    Transform('power', 1.8), form='continuous'),
        ExportEntry(pm, 'feed_rate', 'melt_pressure', 6.0, 350.0),
    ]
    path = write_model_file(tmp_path / 'ident.yaml', entries, name='ident_test',
                            provenance={'bag': 'x'})
    spec = mf.load_model_file(path)
    assert spec.input_names == ('screw_speed', 'feed_rate')
    assert spec.output_names == ('melt_temperature', 'melt_pressure')
    assert spec.inputs[0].transform == mf.Transform('power', 1.8)
    assert spec.inputs[0].unit == 'rpm' and spec.outputs[1].unit == 'psi'
    assert spec.provenance['bag'] == 'x' and spec.provenance['tool'] == 'tse_ident'
    c = d2c(tm)
    ch = spec.channel('melt_temperature', 'screw_speed')
    np.testing.assert_allclose(ch.num, c.num)
    dm = discretise(spec)                                   # the MPC's own realisation
    assert dm.ts == 1.0 and dm.A.shape[0] >= 4 + 24
    # the channel model read back from the file simulates like the estimate
    u = np.sin(np.arange(300) / 7.0)
    back = load_channel_model(spec.channel('melt_pressure', 'feed_rate'))
    np.testing.assert_allclose(simulate(back, u), simulate(pm, u), atol=1e-12)
    cont = load_channel_model(ch, ts=1.0)
    np.testing.assert_allclose(simulate(cont, u), simulate(tm, u), rtol=1e-7, atol=1e-12)


def test_conflicting_signal_descriptions_are_refused():
    m = CASES['eq5.4'].model
    entries = [ExportEntry(m, 'feed_rate', 'melt_pressure', 6.0, 350.0),
               ExportEntry(CASES['eq5.7'].model, 'feed_rate', 'melt_temperature', 5.0, 211.0)]
    with pytest.raises(ValueError, match="'feed_rate' described twice"):
        build_model_spec(entries, name='x')
    with pytest.raises(ValueError, match='form must be'):
        channel_spec(m, output='a', input='b', form='laplace')
