"""``tse-ident correlate`` end to end on real bags with known log-log slopes."""

import contextlib
import io
import json
import math
import re
import shutil
import struct

import numpy as np
import pytest
from tse_bringup.bag_writer import BagWriter
from tse_bringup.lab_result import LabResult

from tse_ident import cli
from tse_ident.lab_records import LAB_RESULT_TYPE, lab_result_cdr, write_quality_bag
from tse_ident.quality_figures import FIGURE_NAMES

NS = '/tse'
RATE_HZ = 2.0                # 100 samples per 50 s container window
SPACING_S = 60.0             # one container per minute
WINDOW = (5.0, 55.0)         # inside each minute
DELAY_S = 1200.0             # the lab's 20 min
BLENDS = (0.3,) * 7 + (0.5,) * 7 + (0.7,) * 6          # the thesis's 20 containers
#: MI of the blends: log-linear mixing of HDPE1 (4.9) and HDPE2 (1.2 g/10 min)
MI_BLEND = {w: math.exp(w * math.log(4.9) + (1 - w) * math.log(1.2)) for w in (0.3, 0.5, 0.7)}
VISCOSITY_SAMPLES = (0, 1, 2, 3, 7, 8, 14, 15)          # 4 x 30 %, 2 x 50 %, 2 x 70 %
#: channel: (level at MI = 1, log-log slope, between-container sigma of ln y, in-window cv)
TRUTH = {
    'die/melt_pressure': (900.0, -0.8, 0.01, 0.005),
    'die/melt_temperature': (215.0, -0.03, 0.002, 0.001),
    'zone_a/melt_temperature': (205.0, -0.04, 0.006, 0.004),
    'zone_a/melt_pressure': (600.0, 0.0, 0.05, None),      # uncorrelated; noise grows
    'zone_b/melt_pressure': (650.0, -0.3, 0.12, 0.05),
    'drive/torque': (60.0, 0.0, 0.03, 0.02),               # uncorrelated
}
PA_CV = {0.3: 0.05, 0.5: 0.08, 0.7: 0.12}                 # P_m at A: flights, kneading


def _expected_r2(b, sigma, ln_mi):
    signal = b * b * np.var(ln_mi)
    return signal / (signal + sigma * sigma)


def _record(seed=21):
    """The thesis's blend runs as a recording with known exponents.

    Twelve 95 % intervals are checked (six outputs against MI and viscosity): all hold for
    about half of the seeds. Seed 21 is one with every true slope at least half an interval
    half-width inside (smallest margin 0.53 of 40 seeds scanned).
    """
    rng = np.random.default_rng(seed)
    n = len(BLENDS)
    mi = np.array([MI_BLEND[w] for w in BLENDS]) * np.exp(0.04 * rng.standard_normal(n))
    visc = 1270.0 * (mi / MI_BLEND[0.5]) ** -0.5           # ln eta = c - 0.5 ln MI
    t = np.arange(0.0, SPACING_S * n, 1.0 / RATE_HZ)
    seg = np.minimum((t // SPACING_S).astype(int), n - 1)
    blend = np.array(BLENDS)
    channels = {f'{NS}/feeder/blend': (t, blend[seg] + 0.003 * rng.standard_normal(t.size))}
    for ch, (c, b, sigma, cv) in TRUTH.items():
        level = c * mi ** b * np.exp(sigma * rng.standard_normal(n))
        cvs = np.array([PA_CV[w] for w in BLENDS])[seg] if cv is None else cv
        channels[f'{NS}/{ch}'] = (t, level[seg] * (1.0 + cvs * rng.standard_normal(t.size)))
    lab = []
    for k in range(n):
        a, e = SPACING_S * k + WINDOW[0], SPACING_S * k + WINDOW[1]
        lab.append((e + DELAY_S, LabResult(a, e, float(mi[k]), float(visc[k])
                                           if k in VISCOSITY_SAMPLES else math.nan)))
    bad = [(SPACING_S * n + DELAY_S + 1, [1.0, 2.0, 3.0]),
           (SPACING_S * n + DELAY_S + 2, [math.nan, 2.0, 3.0, 4.0])]
    return channels, lab, bad, mi


def _run(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope='module')
def record(tmp_path_factory):
    root = tmp_path_factory.mktemp('correlate')
    channels, lab, bad, mi = _record()
    bag = write_quality_bag(root / 'blend_runs', channels=channels, lab=lab + bad,
                            lab_topic=f'{NS}/quality/lab/result')
    return root, bag, channels, lab, mi


@pytest.fixture(scope='module')
def analysed(record):
    root, bag, *_ = record
    out = root / 'out'
    rc, stdout, stderr = _run('correlate', bag, '--out', out)
    assert rc == 0, stderr
    doc = json.loads((out / 'correlation.json').read_text(encoding='utf-8'))
    return out, stdout, stderr, doc


def test_files_are_written(analysed):
    out, *_ = analysed
    names = {p.name for p in out.iterdir()}
    assert names == {'correlation.json', 'correlation.md', *FIGURE_NAMES.values()}
    for name in FIGURE_NAMES.values():
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_recovered_slopes_sit_in_their_confidence_intervals(analysed):
    *_, doc = analysed
    out = {o['channel']: o for o in doc['outputs']}
    assert list(out) == list(TRUTH)
    for ch, (_, b, _, _) in TRUTH.items():
        f = out[ch]['melt_index_fit']
        assert f['n'] == 20
        lo, hi = f['slope_ci']
        assert lo <= b <= hi, (ch, b, f['slope_ci'])
        v = out[ch]['viscosity_fit']
        assert v['n'] == len(VISCOSITY_SAMPLES)
        assert v['slope_ci'][0] <= -2.0 * b <= v['slope_ci'][1], (ch, v['slope_ci'])


def test_candidates_and_the_expected_ranking(analysed, record):
    *_, stdout, _, doc = analysed
    mi = record[4]
    ln_mi = np.log(mi)
    expected = sorted((ch for ch, (_, b, s, _) in TRUTH.items()
                       if b != 0.0 and _expected_r2(b, s, ln_mi) >= 0.5),
                      key=lambda ch: -_expected_r2(TRUTH[ch][1], TRUTH[ch][2], ln_mi))
    assert expected == ['die/melt_pressure', 'die/melt_temperature', 'zone_a/melt_temperature']
    assert doc['candidates'] == expected
    assert doc['ranking'][:3] == expected
    out = {o['channel']: o for o in doc['outputs']}
    for ch in ('zone_a/melt_pressure', 'drive/torque'):          # uncorrelated
        assert not out[ch]['candidate']
        assert any('includes 0' in r for r in out[ch]['reasons']), out[ch]['reasons']
    zb = out['zone_b/melt_pressure']
    assert not zb['candidate'] and any('< r2_min = 0.5' in r for r in zb['reasons'])
    r2 = [out[ch]['melt_index_fit']['r2'] for ch in doc['ranking'][:3]]
    assert r2 == sorted(r2, reverse=True) and r2[-1] >= 0.5
    # stdout: the ranking in that order, then the recommendation line
    lines = stdout.splitlines()
    assert lines[0].split()[:2] == ['rank', 'output']
    assert [ln.split()[1] for ln in lines[1:7]] == doc['ranking']
    assert lines[1].split()[0] == '1' and lines[1].rstrip().endswith('yes')
    assert lines[7] == doc['recommendation']
    assert lines[7] == ('recommendation: controlled-variable candidates die/melt_pressure, '
                        'die/melt_temperature, zone_a/melt_temperature (slope 95 % CI '
                        'excludes 0, R^2 >= 0.5 and change/noise >= 1; ranked by R^2 '
                        'against melt index)')


def test_lab_messages_groups_and_variability(analysed):
    _, _, stderr, doc = analysed
    assert doc['lab']['namespace'] == NS
    assert doc['lab']['n_results'] == 20
    assert doc['lab']['skipped_counts'] == {'wrong length': 1, 'bad values': 1}
    assert '20 lab results in namespace /tse from 1 bag; skipped 2 message(s)' in stderr
    assert doc['groups'] == ['30 %', '50 %', '70 %']
    assert doc['n_viscosity'] == len(VISCOSITY_SAMPLES)
    assert doc['dropped_windows'] == []
    pa = next(o for o in doc['outputs'] if o['channel'] == 'zone_a/melt_pressure')
    cv = [g['within_cv'] for g in pa['variability']]
    np.testing.assert_allclose(cv, [PA_CV[w] for w in (0.3, 0.5, 0.7)], rtol=0.1)
    assert doc['settings'] == {'channels': list(TRUTH), 'blend_channel': 'feeder/blend',
                               'r2_min': 0.5, 'confidence': 0.95, 'snr_min': 1.0,
                               'min_samples': 10, 'blend_step': 0.05}


def test_markdown_table_written_by_the_tool(analysed):
    out, _, _, doc = analysed
    md = (out / 'correlation.md').read_text(encoding='utf-8')
    assert '| output | n | slope [95 % CI] | R^2 | p | change/noise | candidate |' in md
    rows = [ln for ln in md.split('## Against viscosity')[0].splitlines()
            if ln.startswith('| ') and not ln.startswith('| output')]
    assert [r.split('|')[1].strip() for r in rows] == doc['ranking']
    assert rows[0].endswith('| yes |') and '| no: ' in rows[-1]
    top = next(o for o in doc['outputs'] if o['channel'] == doc['ranking'][0])
    assert f"| {top['melt_index_fit']['r2']:.3f} |" in rows[0]


def test_r2_min_and_channels_options(record, tmp_path):
    _, bag, *_ = record
    rc, stdout, _ = _run('correlate', bag, '--out', tmp_path / 'o', '--r2-min', '0.999',
                         '--channels', 'die/melt_pressure', 'drive/torque')
    assert rc == 0
    doc = json.loads((tmp_path / 'o' / 'correlation.json').read_text(encoding='utf-8'))
    r2 = doc['outputs'][0]['melt_index_fit']['r2']
    assert [o['channel'] for o in doc['outputs']] == ['die/melt_pressure', 'drive/torque']
    assert doc['candidates'] == (['die/melt_pressure'] if r2 >= 0.999 else [])
    assert stdout.splitlines()[-1] == doc['recommendation']


def test_a_recording_split_into_two_bags_gives_the_same_answer(record, analysed, tmp_path):
    """The lab results arrive 20 min late: those of the first half's windows are in bag 2."""
    _, _, channels, lab, _ = record
    split = 600.0
    first = {k: (t[t < split], v[t < split]) for k, (t, v) in channels.items()}
    second = {k: (t[t >= split], v[t >= split]) for k, (t, v) in channels.items()}
    a = write_quality_bag(tmp_path / 'a', channels=first,
                          lab=[x for x in lab if x[0] < split])
    b = write_quality_bag(tmp_path / 'b', channels=second,
                          lab=[x for x in lab if x[0] >= split])
    assert all(x[0] >= split for x in lab)             # every result is in bag b
    rc, _, err = _run('correlate', a, b, '--out', tmp_path / 'o')
    assert rc == 0, err
    doc = json.loads((tmp_path / 'o' / 'correlation.json').read_text(encoding='utf-8'))
    whole = analysed[3]
    assert doc['ranking'] == whole['ranking']
    for o, w in zip(doc['outputs'], whole['outputs']):
        assert o['melt_index_fit']['slope'] == pytest.approx(w['melt_index_fit']['slope'],
                                                             rel=1e-12)
    assert {s['source'] for s in doc['samples']} == {0, 1}


def _two_namespace_bag(path):
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 400.0, 0.5)
    with BagWriter(path, fsync=False) as w:
        topics = {}
        for ns in ('/tse', '/line2'):
            topics[ns] = w.add_topic(f'{ns}/quality/lab/result', LAB_RESULT_TYPE)
            for ch in TRUTH:
                topics[ns, ch] = w.add_topic(f'{ns}/{ch}', 'std_msgs/msg/Float64')
        mis = [1.8, 2.4, 3.2, 2.0, 2.9]
        seg = np.minimum((t // 80).astype(int), 4)
        for ns in ('/tse', '/line2'):
            for ch in TRUTH:
                y = 500.0 * np.array(mis)[seg] ** -0.5 * (1 + 0.01 * rng.standard_normal(t.size))
                for ti, yi in zip(t, y):          # little-endian CDR of std_msgs/Float64
                    w.write(topics[ns, ch], int(ti * 1e9),
                            b'\x00\x01\x00\x00' + struct.pack('<d', yi))
            for k, m in enumerate(mis):
                w.write(topics[ns], int((1500 + k) * 1e9),
                        lab_result_cdr(LabResult(80.0 * k + 10, 80.0 * k + 60, m)))
    return path


def test_two_namespaces_need_namespace(tmp_path):
    bag = _two_namespace_bag(tmp_path / 'two')
    rc, out, err = _run('correlate', bag, '--out', tmp_path / 'o')
    assert rc == 1 and out == ''
    assert err.startswith('tse-ident: error: lab results in 2 namespaces: /line2, /tse')
    assert '--namespace' in err and len(err.splitlines()) == 1
    rc, out, err = _run('correlate', bag, '--out', tmp_path / 'o', '--namespace', 'line2')
    assert rc == 0, err
    doc = json.loads((tmp_path / 'o' / 'correlation.json').read_text(encoding='utf-8'))
    assert doc['lab']['namespace'] == '/line2'
    assert doc['outputs'][0]['melt_index_fit']['slope'] == pytest.approx(-0.5, abs=0.02)


@pytest.mark.parametrize('argv, match', [
    (['--r2-min', '1.5'], 'R\\^2 must be in \\[0, 1\\]'),
    (['--r2-min', '-0.1'], 'R\\^2 must be in'),
    (['--r2-min', 'abc'], 'must be a number'),
    (['--r2-min', 'nan'], 'must be in'),
    (['--confidence', '1'], 'confidence level must be in \\(0, 1\\)'),
    (['--min-samples', '1'], 'must be >= 2'),
    (['--min-samples', '2.5'], 'must be an integer'),
    (['--blend-step', '0'], 'mass fraction'),
    (['--channels', 'drive/torque', 'drive/torque'], 'given twice'),
    (['--bogus'], 'unrecognized'),
])
def test_usage_errors_exit_2(record, tmp_path, argv, match):
    _, bag, *_ = record
    rc, _, err = _run('correlate', bag, '--out', tmp_path / 'o', *argv)
    assert rc == 2
    assert re.search(match, err), err
    assert not (tmp_path / 'o').exists()


def test_missing_required_arguments_exit_2(record, tmp_path):
    _, bag, *_ = record
    assert _run('correlate', bag)[0] == 2                    # no --out
    assert _run('correlate', '--out', tmp_path / 'o')[0] == 2  # no bag


def _few(path, n):
    t = np.arange(0.0, 100.0, 0.5)
    return write_quality_bag(path, channels={f'{NS}/{ch}': (t, 100.0 + t) for ch in TRUTH},
                             lab=[(90.0 + k, LabResult(10.0 * k, 10.0 * k + 9, 2.0 + k))
                                  for k in range(n)])


def test_data_errors_exit_1_with_one_line(record, tmp_path):
    _, bag, *_ = record
    cases = {
        'no such file': [tmp_path / 'nothing'],
        "channel 'die/nothing' not found": [bag, '--channels', 'die/nothing'],
        'no lab-result topic': [write_quality_bag(
            tmp_path / 'plain', channels={'/tse/drive/torque': ([0.0, 1.0], [1.0, 2.0])})],
        '2 lab result(s) with a melt index': [_few(tmp_path / 'few', 2)],
        'namespace /nope has no': [bag, '--namespace', 'nope'],
        'same clock': [_few(tmp_path / 'late', 3), '--min-samples', '1000'],
    }
    for match, argv in cases.items():
        rc, out, err = _run('correlate', *argv, '--out', tmp_path / 'o')
        assert rc == 1, (match, err)
        assert out == '' and len(err.splitlines()) == 1 and match in err, (match, err)
    # an interrupted recording names the fix
    cut = tmp_path / 'cut'
    shutil.copytree(bag, cut)
    (cut / 'metadata.yaml').unlink()
    rc, _, err = _run('correlate', cut, '--out', tmp_path / 'o')
    assert rc == 1 and 'tse recover' in err


def test_help_shows_every_default():
    rc, out, _ = _run('correlate', '--help')
    assert rc == 0
    text = ' '.join(out.split())
    for piece in ('(default: 0.5)', '(default: 0.95)', '(default: 10)', '(default: 0.05)',
                  '(default: feeder/blend)', 'default: the only namespace with lab results',
                  'default: die/melt_pressure die/melt_temperature zone_a/melt_temperature '
                  'zone_a/melt_pressure zone_b/melt_pressure drive/torque',
                  'Exit codes: 0 done, 1 the data cannot be analysed'):
        assert piece in text, piece
