"""The README's node-graph picture is the running graph's: regenerated and compared."""
from __future__ import annotations

import re
from pathlib import Path

import pytest
from tse_bringup.cli_graph import graph_topic_tables
from tse_bringup.graph_description import GraphDescription
from tse_bringup.graph_diagram import mermaid_flowchart
from tse_bringup.launcher import GraphLauncher

ROOT = Path(__file__).resolve().parents[1]
GRAPH = 'closed_loop_mpc'


def test_readme_mermaid_block_is_the_running_closed_loop_mpc(domain_id, tmp_path):
    text = (ROOT / 'README.md').read_text(encoding='utf-8')
    m = re.search(r'```mermaid\n(.*?)```', text, re.S)
    assert m, 'README.md has no ```mermaid block'
    graph = GraphDescription.load(GRAPH).with_overrides(
        {'recorder': {'output_dir': str(tmp_path)}})
    launcher = GraphLauncher(graph, domain_id=domain_id, use_sim_time=True,
                             log_sink=lambda line: None)
    try:
        launcher.start()
        launcher.wait_ready(60.0)
        pubs, subs = graph_topic_tables(launcher)
    finally:
        launcher.stop()
        launcher.close()
    chart = mermaid_flowchart(pubs, subs, namespace=graph.namespace)
    assert m.group(1) == chart, (
        f'README.md graph is stale; regenerate with `tse graph-diagram {GRAPH}`:\n{chart}')


pytestmark = pytest.mark.slow
