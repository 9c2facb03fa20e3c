"""Has every endpoint of a running graph matched its peers? Read from the nodes' own reports.

A sample reaches only the subscriptions its publisher has already matched, and only the
publishing process knows which those are (discovery takes 0.02-3 s, pairwise, after a node is
visible). Every :class:`tse_bringup.base_node.TseNode` reports its counts in its
``<node>: links`` diagnostics status (keys ``publisher <topic>`` and ``subscription <topic>``).
An observer that sees ``k`` subscriptions of a topic in the graph knows a publisher is
matched when it reports at least ``k``; likewise for subscriptions and publishers.

Pure module (no rclpy): the scenario runner feeds it the statuses it received and the counts
its own node sees, and waits until nothing is left before it starts the clock.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

__all__ = ['LINKS_COMPONENT', 'IGNORED_TOPICS', 'NodeLinks', 'links_of_status',
           'unmatched_links']

LINKS_COMPONENT = 'links'     # the component name of the status (``<node>: links``)

# Infrastructure topics every node has: a late match loses a log line or a parameter event,
# never a sample of the run (the recorder's bag checks count those topics separately).
IGNORED_TOPICS = ('/rosout', '/parameter_events', '/diagnostics')

NodeLinks = dict[tuple[str, str], int]   # (kind 'publisher' | 'subscription', topic) -> matched


def links_of_status(name: str, values: Mapping[str, str]) -> tuple[str, NodeLinks] | None:
    """``(node, links)`` from a ``<node>: links`` status, None for any other status."""
    node, sep, component = name.rpartition(': ')
    if not sep or component != LINKS_COMPONENT:
        return None
    links: NodeLinks = {}
    for key, value in values.items():
        kind, _, topic = key.partition(' ')
        if kind in ('publisher', 'subscription') and topic:
            try:
                links[(kind, topic)] = int(value)
            except ValueError:
                continue
    return node, links


def unmatched_links(links: Mapping[str, NodeLinks], nodes: Iterable[str],
                    subscriptions_seen: Callable[[str], int],
                    publishers_seen: Callable[[str], int],
                    ignored: Iterable[str] = IGNORED_TOPICS) -> list[str]:
    """What is not matched yet, one line each (empty: every endpoint matched).

    ``links`` holds the latest report of each node (fully qualified name); ``nodes`` are the
    nodes that must have reported; ``subscriptions_seen(topic)`` / ``publishers_seen(topic)``
    count the endpoints the observer sees on a topic.
    """
    skip = set(ignored)
    out = [f'{node}: no links report yet' for node in nodes if node not in links]
    for node, node_links in sorted(links.items()):
        for (kind, topic), matched in sorted(node_links.items()):
            if topic in skip:
                continue
            if kind == 'publisher':
                seen, peers = subscriptions_seen(topic), 'subscriptions'
            else:
                seen, peers = publishers_seen(topic), 'publishers'
            if matched < seen:
                out.append(f'{node}: {kind} {topic} matched {matched} of the {seen} {peers} '
                           f'in the graph')
    return out
