"""A controller node given a bad model file exits in seconds with a one-line reason."""
from __future__ import annotations

import copy
import time

import pytest
import yaml

from tse_bringup.testing.ros_processes import NodeSubprocess
from tse_mpc.model_file import load_model_file, model_to_dict
from tse_mpc.multimodel import load_multimodel

EXIT_S = 30.0     # node start (imports) is 2-5 s on a loaded 2-core machine; before: 107 s


def _thesis_ch6() -> dict:
    return model_to_dict(load_model_file('thesis_ch6'))


def _delay(seconds: float):
    def edit(d: dict) -> None:
        d['channels'][1]['delay_s'] = seconds
    return edit


def _unstable(d: dict) -> None:
    d['channels'][2]['den'] = [1.0, -0.2116, 0.01437]


def _run_to_exit(module: str, domain: int, params: dict) -> tuple[int, str, float]:
    t0 = time.monotonic()
    with NodeSubprocess(module, domain, namespace='/model_test', params=params) as node:
        try:
            code = node.wait(EXIT_S)
        except Exception:   # still running: the bad model was accepted (or is still building)
            code = None
    return code, node.output(), time.monotonic() - t0


def _assert_one_line_reason(code, out: str, took: float, *needles: str) -> None:
    assert code == 2, f'exit code {code} after {took:.1f} s:\n{out}'
    assert 'Traceback' not in out, out
    reasons = [line for line in out.splitlines() if 'configuration error' in line]
    assert len(reasons) == 1, out
    for needle in needles:
        assert needle in reasons[0], reasons[0]
    assert took < EXIT_S


@pytest.mark.parametrize('edit, needles', [
    (_delay(1e6), ['channels[1] (melt_temperature<-feed_rate)', 'MAX_DELAY_SAMPLES']),
    (_delay(3000.0), ['channels[1]', '3000 samples', 'maximum 300 samples']),
    (_unstable, ['channels[2] (melt_pressure<-feed_rate)', 'not stable', 'allow_unstable']),
], ids=['delay_1e6', 'delay_3000', 'unstable_pole'])
def test_mpc_node_exits_quickly_on_a_bad_model_file(domain, tmp_path, edit, needles):
    data = _thesis_ch6()
    edit(data)
    path = tmp_path / 'bad_model.yaml'
    path.write_text(yaml.safe_dump(data))
    code, out, took = _run_to_exit('tse_mpc.mpc_node', domain, {'model_file': str(path)})
    _assert_one_line_reason(code, out, took, str(path), *needles)
    print(f'mpc_node refused {path.name} in {took:.1f} s')


def test_mpc_node_refuses_a_model_too_large_at_its_own_sample_time(domain):
    code, out, took = _run_to_exit('tse_mpc.mpc_node', domain, {'ts_s': 0.05})
    _assert_one_line_reason(code, out, took, 'model thesis_ch6', '1120 samples at ts 0.05 s')


def test_unstable_model_allowed_by_the_file_starts(domain, tmp_path):
    data = _thesis_ch6()
    _unstable(data)
    data['allow_unstable'] = True
    path = tmp_path / 'unstable_ok.yaml'
    path.write_text(yaml.safe_dump(data))
    with NodeSubprocess('tse_mpc.mpc_node', domain, namespace='/model_test',
                        params={'model_file': str(path)}) as node:
        t0 = time.monotonic()
        while not any('MPC on' in line for line in node.lines):
            assert node.popen.poll() is None, node.output()
            assert time.monotonic() - t0 < 60.0, node.output()
            time.sleep(0.05)


@pytest.mark.parametrize('module', ['tse_mpc.npi_node', 'tse_mpc.scheduler_node'])
def test_multimodel_node_exits_quickly_on_an_unstable_regime(domain, tmp_path, module):
    from importlib.resources import files
    doc = yaml.safe_load((files('tse_mpc') / 'models' / 'thesis_ch7_local.yaml').read_text())
    doc = copy.deepcopy(doc)
    doc['regimes'][2]['armax']['beta'] = -1.02
    path = tmp_path / 'bad_multimodel.yaml'
    path.write_text(yaml.safe_dump(doc))
    code, out, took = _run_to_exit(module, domain, {'model_file': str(path)})
    _assert_one_line_reason(code, out, took, str(path), 'regimes[2]', 'unstable')


def test_shipped_multimodel_still_loads():
    assert load_multimodel(None).names == ('regime1', 'regime2', 'regime3')
