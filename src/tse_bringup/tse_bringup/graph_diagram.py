"""The node graph as a Mermaid flowchart, from what the running nodes publish and subscribe.

:func:`mermaid_flowchart` is pure (topic tables in, text out); ``tse graph-diagram GRAPH``
starts the graph, reads every node's publishers and subscriptions from the ROS graph and
prints the chart, so the picture in the README is the running graph's, not a drawing.

An edge ``a --> b`` carries the topics ``a`` publishes and ``b`` subscribes (names relative to
the graph's namespace). A node that subscribes to more than ``collapse_over`` topics (the
recorder takes them all) gets one dashed edge per publisher labelled with the count.
Infrastructure topics (``/rosout``, ``/parameter_events``, ``/diagnostics``, the clock)
are left out unless named in ``keep``.
"""
from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

__all__ = ['mermaid_flowchart', 'relative_topic', 'INFRASTRUCTURE']

INFRASTRUCTURE = ('/rosout', '/parameter_events', '/diagnostics', '/clock')


def relative_topic(topic: str, namespace: str) -> str:
    """``/tse/die/melt_temperature`` under ``/tse`` -> ``die/melt_temperature``."""
    ns = '/' + namespace.strip('/')
    if ns != '/' and topic.startswith(ns + '/'):
        return topic[len(ns) + 1:]
    return topic


def _is_infrastructure(topic: str, namespace: str) -> bool:
    ns = '/' + namespace.strip('/')
    return any(topic == t or topic == ns + t for t in INFRASTRUCTURE) \
        or topic.endswith('/_action/status')


def _node_id(name: str) -> str:
    return re.sub(r'\W', '_', name.strip('/')) or 'root'


def mermaid_flowchart(publishes: Mapping[str, Iterable[str]],
                      subscribes: Mapping[str, Iterable[str]], namespace: str = '/',
                      collapse_over: int = 8, keep: Iterable[str] = (),
                      direction: str = 'LR') -> str:
    """A ``flowchart`` of node -> node edges labelled with the topics between them."""
    keep = set(keep)

    def topics(names: Iterable[str]) -> set[str]:
        return {t for t in names if t in keep or not _is_infrastructure(t, namespace)}

    pubs = {n: topics(t) for n, t in publishes.items()}
    subs = {n: topics(t) for n, t in subscribes.items()}
    nodes = sorted(set(pubs) | set(subs))
    lines = [f'flowchart {direction}']
    for n in nodes:
        lines.append(f'  {_node_id(n)}["{n}"]')
    for a in nodes:
        for b in nodes:
            if a == b:
                continue
            shared = sorted(pubs.get(a, set()) & subs.get(b, set()))
            if not shared:
                continue
            if len(subs.get(b, ())) > collapse_over:
                count = f'{len(shared)} topic' + ('s' if len(shared) > 1 else '')
                lines.append(f'  {_node_id(a)} -.->|"{count}"| {_node_id(b)}')
            else:
                label = '<br>'.join(relative_topic(t, namespace) for t in shared)
                lines.append(f'  {_node_id(a)} -->|"{label}"| {_node_id(b)}')
    return '\n'.join(lines) + '\n'
