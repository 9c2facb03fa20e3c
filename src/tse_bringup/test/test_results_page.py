"""Result pages: the table, the provenance header and the JSON next to the page."""
from __future__ import annotations

import json

import pytest

from tse_bringup.results_page import ResultsPage, format_number, markdown_table


def test_table_cells_and_shape():
    t = markdown_table(['case', 'p99 (ms)', 'ok'], [['a|b', 0.76612, True], ['c', 12345.6, None]])
    lines = t.splitlines()
    assert lines[0] == '| case | p99 (ms) | ok |'
    assert lines[1] == '|---|---|---|'
    assert lines[2] == '| a\\|b | 0.7661 | true |'
    assert lines[3] == '| c | 12346 | — |'
    with pytest.raises(ValueError, match='2 cells, the header 3'):
        markdown_table(['a', 'b', 'c'], [[1, 2]])


def test_format_number():
    assert format_number(22.912) == '22.91'
    assert format_number(float('nan')) == 'nan'
    assert format_number(64000) == '64000'
    assert format_number(1.0e-11) == '1e-11'


def test_page_has_command_commit_load_and_json(tmp_path):
    page = ResultsPage('plant_core', 'Plant step time', command=['bench/x.py', '--n', '5'],
                       note='Best / median of 5.')
    page.table(['profile', 'µs'], [['thesis_ch6', 22.9]], caption='CPU time per step:')
    page.figure(tmp_path / 'fig.png', 'the figure', tmp_path)
    md_path = page.write(tmp_path, data={'thesis_ch6': 22.9})
    md = md_path.read_text()
    assert md.startswith('# Plant step time\n')
    assert 'Written by `bench/x.py --n 5` on ' in md and 'UTC, commit `' in md
    assert 'load average (1/5/15 min)' in md and 'Do not edit: run the command again.' in md
    assert '| thesis_ch6 | 22.9 |' in md and '![the figure](fig.png)' in md
    blob = json.loads((tmp_path / 'plant_core.json').read_text())
    assert blob['data'] == {'thesis_ch6': 22.9}
    prov = blob['provenance']
    assert prov['command'] == 'bench/x.py --n 5' and len(prov['load_average_end']) == 3
    assert prov['commit'] != 'unknown'                    # the test runs in the checkout


def test_page_name_is_a_plain_stem():
    with pytest.raises(ValueError, match='plain file stem'):
        ResultsPage('../evil', 'x')


def test_a_page_made_after_its_run_shows_the_load_when_the_run_started(tmp_path):
    page = ResultsPage('late', 'Made from a summary', started_load=(12.3456, 9.0, 7.5))
    md = page.write(tmp_path).read_text()
    assert 'load average (1/5/15 min) 12.35 / 9 / 7.5 at the start and ' in md
    blob = json.loads((tmp_path / 'late.json').read_text())
    assert blob['provenance']['load_average'] == [12.35, 9.0, 7.5]
    assert blob['provenance']['load_average_end'] != [12.35, 9.0, 7.5]    # taken at write
