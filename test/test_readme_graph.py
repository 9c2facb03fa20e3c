"""The README's node-graph picture is the running graph's: regenerated and compared."""
from __future__ import annotations

import re
from pathlib import Path

import pytest
from tse_bringup.cli_graph import running_graph_chart
from tse_bringup.graph_description import GraphDescription

ROOT = Path(__file__).resolve().parents[1]
GRAPH = 'closed_loop_mpc'

pytestmark = pytest.mark.slow


def test_readme_mermaid_block_is_the_running_closed_loop_mpc(domain_id):
    text = (ROOT / 'README.md').read_text(encoding='utf-8')
    m = re.search(r'```mermaid\n(.*?)```', text, re.S)
    assert m, 'README.md has no ```mermaid block'
    chart = running_graph_chart(GraphDescription.load(GRAPH), domain_id)
    assert m.group(1) == chart, (
        f'README.md graph is stale; regenerate with `tse graph-diagram {GRAPH}`:\n{chart}')
