"""The Mermaid flowchart of a node graph, from topic tables."""
from __future__ import annotations

from tse_bringup.graph_diagram import mermaid_flowchart, relative_topic


def test_edges_carry_the_topics_between_nodes_and_collapse_a_recorder():
    pubs = {'sim': {'/tse/die/melt_temperature', '/tse/drive/screw_speed', '/rosout',
                    '/tse/diagnostics', '/clock'},
            'mpc': {'/tse/drive/screw_speed/command', '/parameter_events'},
            'recorder': set()}
    subs = {'sim': {'/tse/drive/screw_speed/command', '/clock'},
            'mpc': {'/tse/die/melt_temperature', '/tse/drive/screw_speed'},
            'recorder': {f'/tse/t{i}' for i in range(8)} | {'/tse/die/melt_temperature'}}
    chart = mermaid_flowchart(pubs, subs, namespace='/tse', collapse_over=8)
    lines = chart.splitlines()
    assert lines[0] == 'flowchart LR'
    assert '  mpc -->|"drive/screw_speed/command"| sim' in lines
    assert '  sim -->|"die/melt_temperature<br>drive/screw_speed"| mpc' in lines
    assert '  sim -.->|"1 topic"| recorder' in lines               # 9 subscriptions > 8
    assert not any('rosout' in x or 'clock' in x or 'diagnostics' in x for x in lines)
    assert not any(x.startswith('  recorder -') for x in lines)


def test_relative_topic():
    assert relative_topic('/line1/tse/die/melt_pressure', '/line1/tse') == 'die/melt_pressure'
    assert relative_topic('/other/x', 'tse') == '/other/x'
