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


def test_topic_tables_that_never_fill_raise_instead_of_drawing_a_partial_graph(domain_id):
    """A graph node that is never discovered keeps the tables unsettled: the reading raises
    GraphNotReady at the timeout rather than returning a table without that node's edges."""
    from types import SimpleNamespace

    from tse_bringup.cli_graph import graph_topic_tables
    from tse_bringup.graph_description import NodeLaunch
    from tse_bringup.launcher import GraphNotReady

    absent = NodeLaunch(name='never_started', module='tse_mpc.ewma_filter_node')
    # stands in for a GraphLauncher: the reading needs only its domain and graph
    launcher = SimpleNamespace(domain_id=domain_id, graph=GraphDescription(
        name='absent', description='', namespace='tse', nodes=(absent,)))
    with pytest.raises(GraphNotReady, match='did not stay unchanged for 0.5 s within 2 s'):
        graph_topic_tables(launcher, settle_s=0.5, timeout_s=2.0)
