"""The tse-ident command line: design, fit --json (CSV and bag), validate, report, errors."""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tse_mpc import model_file as mf

from tse_ident import cli
from tse_ident import excitation_design as xd
from tse_ident.pem import simulate
from tse_ident.preprocess import detrend
from tse_ident.records import IdData, write_bag
from tse_ident.thesis_models import CASES
from tse_ident.validation import fit_percent


TRUTH = CASES['eq4.13'].model


def _speed_record(seed=0, n_values=150, hold=20.0, ts=1.0):
    rng = np.random.default_rng(seed)
    speed = xd.rbs(n_values, (0.0, 0.3), (120.0, 160.0), hold, rng=rng).sample(ts)
    u = speed ** 1.8 - 140.0 ** 1.8
    e = 0.01 * rng.standard_normal(u.size)
    tm = 211.0 + simulate(TRUTH, u, e)
    return speed, tm, u


@pytest.fixture(scope='module')
def csv_record(tmp_path_factory):
    speed, tm, u = _speed_record()
    path = tmp_path_factory.mktemp('cli') / 'run.csv'
    IdData(1.0, {'drive/screw_speed': speed, 'die/melt_temperature': tm}, t0=50.0).to_csv(path)
    return path, speed, tm


def run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


FIT = ('--input', 'drive/screw_speed', '--output', 'die/melt_temperature',
       '--transform', 'N**1.8')


def test_fit_json_keys_and_values(capsys, csv_record):
    path, speed, tm = csv_record
    rc, out, _ = run(capsys, 'fit', path, *FIT, '--structure', 'armax', '--na', 2, '--nb', 2,
                     '--nc', 2, '--nk', 1, '--json')
    assert rc == 0
    d = json.loads(out)
    assert d['structure'] == 'armax'
    assert (d['na'], d['nb'], d['nc'], d['nd'], d['nf'], d['nk'], d['ts']) == (2, 2, 2, 0, 0, 1,
                                                                               1.0)
    assert len(d['A']) == 3 and d['A'][0] == 1.0 and d['B'][0] == 0.0 and len(d['B']) == 3
    assert d['D'] == [1.0] and d['F'] == [1.0] and d['C'][0] == 1.0
    for p in ('A', 'B', 'C', 'D', 'F'):
        assert len(d[p + '_std']) == len(d[p])
    z = (np.array(d['A'][1:]) - TRUTH.A[1:]) / np.array(d['A_std'][1:])
    assert np.all(np.abs(z) < 4), z
    # fit on the whole record, model simulated from the start, after the same detrending
    y, _ = detrend(tm)
    u, _ = detrend(speed ** 1.8)
    assert d['fit_percent'] == pytest.approx(fit_percent(y, simulate(TRUTH, u)), abs=2.0)
    assert d['fit_one_step_percent'] > d['fit_percent']
    assert np.isfinite(d['aic']) and d['fpe'] > 0


def test_fit_order_search_and_model_file(capsys, csv_record, tmp_path):
    path, *_ = csv_record
    mfile = tmp_path / 'm.yaml'
    rc, out, err = run(capsys, 'fit', path, *FIT, '--structure', 'armax',
                       '--search', 'na=1:2;nb=2;nc=1:2;nk=1:2', '--json', '--model-file', mfile,
                       '--input-nominal', 140, '--output-nominal', 211)
    assert rc == 0, err
    d = json.loads(out)
    assert len(d['search']) == 8
    assert d['search'][0]['aic'] == min(r['aic'] for r in d['search'])
    assert (d['na'], d['nk']) == (2, 1)
    spec = mf.load_model_file(mfile)
    assert spec.input_names == ('screw_speed',) and spec.output_names == ('melt_temperature',)
    assert spec.inputs[0].nominal == 140.0 and spec.inputs[0].transform.exponent == 1.8


def test_fit_on_a_10hz_bag_with_downsampling(capsys, tmp_path):
    speed, tm, _ = _speed_record(seed=1, n_values=120)
    t = 100.0 + np.arange(speed.size * 10) * 0.1
    s10 = np.repeat(speed, 10)
    tm10 = np.repeat(tm, 10) + 0.002 * np.random.default_rng(2).standard_normal(t.size)
    bag = tmp_path / 'bag'
    write_bag(bag, {'/tse/drive/screw_speed': (t, s10), '/tse/die/melt_temperature': (t, tm10)},
              storage='sqlite3')
    rc, out, err = run(capsys, 'fit', bag, *FIT, '--ts', 1.0, '--ewma-alpha', 0.5,
                       '--structure', 'oe', '--nb', 2, '--nf', 2, '--json')
    assert rc == 0, err
    d = json.loads(out)
    assert d['structure'] == 'oe' and d['ts'] == 1.0 and d['A'] == [1.0] and len(d['F']) == 3
    assert d['fit_percent'] > 80.0
    assert d['metadata']['pipeline']['ewma_alpha_output'] == 0.5


def test_validate_and_report(capsys, csv_record, tmp_path):
    path, *_ = csv_record
    model = tmp_path / 'tm.json'
    rc, _, err = run(capsys, 'fit', path, *FIT, '--save', model)
    assert rc == 0, err
    rc, out, _ = run(capsys, 'validate', path, '--model', model, '--json')
    assert rc == 0
    v = json.loads(out)
    saved = json.loads(model.read_text())
    assert v['fit_percent'] == pytest.approx(saved['fit_percent'])
    assert v['white'] in (True, False) and v['dof'] == 23
    rc, out, _ = run(capsys, 'validate', path, '--model', model, '--start-fraction', 0.5)
    assert rc == 0 and 'Ljung-Box' in out
    rc, out, _ = run(capsys, 'report', path, '--model', model, '--out', tmp_path / 'rep')
    assert rc == 0
    md = (tmp_path / 'rep' / 'report.md').read_text()
    assert '| a1 |' in md and 'Ljung-Box' in md and 'zeros outside unit circle' in md
    for name in ('timeseries', 'impulse', 'spectra', 'residuals', 'step', 'pole_zero', 'bode',
                 'nyquist'):
        png = tmp_path / 'rep' / f'{name}.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_design_subcommands(capsys, tmp_path):
    out_file = tmp_path / 'rbs.json'
    rc, _, err = run(capsys, 'design', 'rbs', '--tau-p', 10, '--ts', 1, '--k', 2.5,
                     '--n-values', 120, '--levels', 120, 160, '--hold', 60, '--seed', 4,
                     '--channel', 'drive/screw_speed/command', '--unit', 'rpm', '--out', out_file)
    assert rc == 0 and '120 values x 60 s' in err
    seq = xd.ExcitationSequence.from_json(out_file.read_text())
    assert set(seq.values) == {120.0, 160.0} and seq.channel == 'drive/screw_speed/command'
    assert seq.design['band'][1] == pytest.approx(xd.upper_band_edge(10, 1, 2.5))
    rc, out, _ = run(capsys, 'design', 'stairs', '--center', 6, '--step', 1, '--n-steps', 2,
                     '--hold', 600)
    assert json.loads(out)['values'] == [6, 7, 8, 7, 6, 5, 4, 5, 6]
    rc, out, _ = run(capsys, 'design', 'timing', '--tau-p', 16, '--ts', 1)
    t = json.loads(out)
    assert (t['ts_min'], t['ts_max'], t['ts_ok']) == (0.8, 1.6, True)


@pytest.mark.parametrize('argv,match', [
    (('--input', 'nope', '--output', 'die/melt_temperature'), "channel 'nope' not found"),
    (('--input', 'drive/screw_speed', '--output', 'die/melt_temperature', '--transform',
      'log N'), 'cannot parse transform'),
    (('--input', 'drive/screw_speed', '--output', 'die/melt_temperature', '--na', 10, '--nb',
      10, '--structure', 'arx', '--estimation-fraction', 0.05), 'needs at least 200'),
])
def test_errors_exit_2_with_one_line(capsys, csv_record, argv, match):
    path, *_ = csv_record
    rc, out, err = run(capsys, 'fit', path, *argv)
    assert rc == 2 and out == ''
    assert err.startswith('tse-ident: error:') and match in err


def test_design_bounds_error(capsys):
    rc, _, err = run(capsys, 'design', 'steps', '--values', 100, 200, '--hold', 1,
                     '--upper', 170)
    assert rc == 2 and 'outside' in err


def test_umbrella_plugin_registers_ident(capsys):
    parser = argparse.ArgumentParser(prog='tse')
    cli.register(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(['ident', 'design', 'timing', '--tau-p', '10'])
    assert args.func(args) == 0
    assert json.loads(capsys.readouterr().out)['ts_max'] == 1.0


def test_console_script():
    exe = Path(sys.executable).with_name('tse-ident')
    r = subprocess.run([str(exe), 'design', 'timing', '--tau-p', '50', '--ts', '3'],
                       capture_output=True, text=True, timeout=60, env=dict(os.environ))
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)['ts_ok'] is True


def test_validate_on_rest_scores_the_second_part(capsys, csv_record):
    path, *_ = csv_record
    rc, out, _ = run(capsys, 'fit', path, *FIT, '--validate-on', 'rest', '--json')
    rest = json.loads(out)
    rc2, out2, _ = run(capsys, 'fit', path, *FIT, '--json')
    whole = json.loads(out2)
    assert rc == rc2 == 0
    np.testing.assert_array_equal(rest['A'], whole['A'])          # same estimate
    assert rest['fit_percent'] != whole['fit_percent']
    assert rest['metadata']['validate_on'] == 'rest'


def test_excite_starts_the_node_with_the_sequences(capsys, monkeypatch, tmp_path):
    from tse_ident import excitation_node
    seen = {}
    monkeypatch.setattr(excitation_node, 'main', lambda a: seen.setdefault('args', a) and 0)
    a, b = tmp_path / 'a.json', tmp_path / 'b.json'
    rc, _, _ = run(capsys, 'excite', a, b, '-p', 'period_s:=0.5')
    assert rc == 0
    assert seen['args'] == ['--ros-args', '-p', f'sequence_files:=[{a},{b}]', '-r',
                            '__ns:=/tse', '-p', 'period_s:=0.5']


# ---------------------------------------------------------------------------------------------
# fit: what was filled, the samples used, the defaults in --help

def _write_csv(path, t, columns):
    """CSV with NaN cells (IdData.to_csv refuses non-finite samples)."""
    with open(path, 'w', newline='') as fh:
        fh.write(','.join(['t', *columns]) + '\n')
        for i, ti in enumerate(t):
            fh.write(','.join(repr(float(x)) for x in [ti, *(c[i] for c in columns.values())])
                     + '\n')
    return path


def _gap_csv(tmp_path, nan_slice):
    speed, tm, _ = _speed_record()
    tm = tm.copy()
    tm[nan_slice] = np.nan
    t = 50.0 + np.arange(speed.size)
    return _write_csv(tmp_path / 'gap.csv', t, {'drive/screw_speed': speed,
                                               'die/melt_temperature': tm}), speed.size


def test_fit_prints_and_stores_a_filled_nan_gap(capsys, tmp_path):
    path, n = _gap_csv(tmp_path, slice(1000, 1004))       # t = 1050..1053 s
    rc, out, err = run(capsys, 'fit', path, *FIT, '--json')
    assert rc == 0, err
    d = json.loads(out)                                   # stdout is the JSON alone
    lines = err.splitlines()
    assert 'filled drive/screw_speed: no gaps (limit 5 s)' in lines
    assert ('filled die/melt_temperature: 1 gap (NaN/inf: 1, missing messages: 0), 4 samples '
            'at 1 s held at the last finite value; longest 5 s between finite samples, from '
            '1049 s (limit 5 s)') in lines
    filled = d['metadata']['samples']['filled']
    assert filled['die/melt_temperature'] == {
        'gaps': 1, 'nan_gaps': 1, 'samples': 4, 'longest_s': 5.0, 'longest_start_s': 1049.0,
        'limit_s': 5.0, 'nan_limit_s': 5.0, 'method': 'zoh'}
    assert filled['drive/screw_speed']['gaps'] == filled['drive/screw_speed']['samples'] == 0
    assert filled['drive/screw_speed']['longest_start_s'] is None
    assert d['metadata']['samples']['total'] == n


def test_fit_gap_over_the_limit_names_signal_start_and_length(capsys, tmp_path):
    path, _ = _gap_csv(tmp_path, slice(1000, 1005))       # 6 s between finite samples > 5 s
    rc, out, err = run(capsys, 'fit', path, *FIT, '--json')
    assert rc == 2 and out == '' and len(err.splitlines()) == 1
    assert err.startswith("tse-ident: error: channel 'die/melt_temperature': 5 non-finite "
                          'samples from 1050 s to 1054 s, 6 s between finite samples (limit 5 s)')
    assert '--max-gap' in err
    rc, out, err = run(capsys, 'fit', path, *FIT, '--json', '--max-gap', 6)
    assert rc == 0, err
    f = json.loads(out)['metadata']['samples']['filled']['die/melt_temperature']
    assert (f['gaps'], f['samples'], f['longest_s'], f['limit_s']) == (1, 5, 6.0, 6.0)


def test_fit_without_gaps_says_so_and_stores_the_sample_ranges(capsys, csv_record):
    path, speed, _ = csv_record
    rc, out, err = run(capsys, 'fit', path, *FIT, '--json')
    assert rc == 0, err
    for name in ('drive/screw_speed', 'die/melt_temperature'):
        assert f'filled {name}: no gaps (limit 5 s)' in err.splitlines()
    s = json.loads(out)['metadata']['samples']
    n = speed.size
    assert (s['total'], s['raw_total'], s['ts_s'], s['raw_ts_s'], s['t0_s']) == (n, n, 1.0,
                                                                                1.0, 50.0)
    assert s['estimation'] == [0, n // 2] and s['validation'] == [0, n]
    assert s['detrend'] == 'linear'
    assert f'samples: {n} x 1 s from 50 s; estimation [0, {n // 2}), validation [0, {n})' in err
    rc, out, _ = run(capsys, 'fit', path, *FIT, '--json', '--estimation-fraction', 0.3,
                     '--validate-on', 'rest', '--detrend', 'constant')
    s = json.loads(out)['metadata']['samples']
    k = round(0.3 * n)
    assert s['estimation'] == [0, k] and s['validation'] == [k, n] and s['detrend'] == 'constant'


def test_fit_on_a_bag_counts_nan_runs_and_missing_messages(capsys, tmp_path):
    speed, tm, _ = _speed_record(seed=3, n_values=60)
    t = 100.0 + np.arange(speed.size * 10) * 0.1
    s10, tm10 = np.repeat(speed, 10), np.repeat(tm, 10)
    tm10[7000:7003] = np.nan                              # 3 NaN samples: 0.4 s <= 0.5 s
    keep = np.ones(t.size, bool)
    keep[5000:5003] = False                               # 3 messages lost
    bag = tmp_path / 'bag'
    write_bag(bag, {'/tse/drive/screw_speed': (t[keep], s10[keep]),
                    '/tse/die/melt_temperature': (t + 0.03, tm10)})
    rc, out, err = run(capsys, 'fit', bag, *FIT, '--ts', 1.0, '--json', '--save',
                       tmp_path / 'm.json')
    assert rc == 0, err
    s = json.loads(out)['metadata']['samples']
    assert json.loads((tmp_path / 'm.json').read_text())['metadata']['samples'] == s
    sp, tmf = s['filled']['drive/screw_speed'], s['filled']['die/melt_temperature']
    assert (sp['gaps'], sp['nan_gaps'], sp['samples']) == (1, 0, 3)
    assert (tmf['gaps'], tmf['nan_gaps'], tmf['samples']) == (1, 1, 3)
    assert sp['longest_s'] == pytest.approx(0.4) and tmf['longest_s'] == pytest.approx(0.4)
    assert sp['longest_start_s'] == pytest.approx(599.9)
    assert tmf['longest_start_s'] == pytest.approx(799.93)
    assert 'filled drive/screw_speed: 1 gap (NaN/inf: 0, missing messages: 1), 3 samples at ' \
           '0.1 s' in err
    # the sample ranges are at the model's ts, the fill counts at the raw time base
    assert (s['ts_s'], s['raw_ts_s'], s['t0_s']) == (1.0, 0.1, pytest.approx(100.03))
    assert s['raw_total'] == t.size - 1                   # the output starts 0.03 s later
    assert s['total'] == -(-s['raw_total'] // 10)         # resample_poly: ceil(n / 10)
    assert s['estimation'] == [0, round(s['total'] / 2)] and s['validation'] == [0, s['total']]


def test_fit_help_shows_every_default(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(['fit', '--help'])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    flat = ' '.join(text.split())
    for shown in ('--structure {arx,armax,oe,bj} model structure (default: armax)',
                  '--nk NK input delay (samples) (default: 1)',
                  'the thesis (default: 0.5)', '(default: linear)', '(default: whole)',
                  '(default: identity)', '--criterion {aic,fpe,fit} ranking of --search '
                  '(default: aic)'):
        assert shown in flat, shown
    # what happens by default, in words
    for phrase in ('holding the last finite value, up to --max-gap per gap',
                   'default: 5 raw intervals', 'on the first half of the samples',
                   'scores the simulated fit (eq. 4.8) and the one-step fit on all samples',
                   'removes a least-squares line', 'metadata.samples'):
        assert phrase in flat, phrase
    # every option's help states its default, apart from -h and the required ones
    options = text.split('options:', 1)[1]
    blocks = [' '.join(b.split()) for b in options.split('\n  -') if b.strip()]
    assert len(blocks) >= 30
    for b in blocks:
        if b.startswith(('h, --help', '-input', '-output')):
            continue
        assert '(default' in b or 'default:' in b, b
