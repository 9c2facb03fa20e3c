"""graph_links: the links statuses parsed, and every kind of unmatched endpoint named."""
from __future__ import annotations

from tse_bringup.graph_links import links_of_status, unmatched_links


def test_links_of_status_reads_only_links_statuses():
    node, links = links_of_status('/tse/mpc: links', {
        'publisher /tse/drive/screw_speed/command': '1', 'subscription /clock': '2',
        'subscription /tse/die/melt_temperature': 'n/a', 'other': '3'})
    assert node == '/tse/mpc'
    assert links == {('publisher', '/tse/drive/screw_speed/command'): 1,
                     ('subscription', '/clock'): 2}
    assert links_of_status('/tse/mpc', {'mode': 'AUTO'}) is None
    assert links_of_status('/tse/ewma_filter: die/melt_pressure', {}) is None


def _seen(counts):
    return lambda topic: counts.get(topic, 0)


def test_unmatched_links_names_publishers_subscriptions_and_silent_nodes():
    links = {'/tse/extruder_sim': {('publisher', '/tse/drive/screw_speed'): 1,
                                   ('publisher', '/clock'): 3,
                                   ('publisher', '/rosout'): 0},
             '/tse/mpc': {('subscription', '/tse/drive/screw_speed'): 1,
                          ('subscription', '/clock'): 0}}
    subs = _seen({'/tse/drive/screw_speed': 2, '/clock': 3, '/rosout': 1})
    pubs = _seen({'/tse/drive/screw_speed': 1, '/clock': 1})
    left = unmatched_links(links, ['/tse/extruder_sim', '/tse/mpc', '/tse/recorder'], subs, pubs)
    assert left == [
        '/tse/recorder: no links report yet',
        '/tse/extruder_sim: publisher /tse/drive/screw_speed matched 1 of the 2 subscriptions '
        'in the graph',
        '/tse/mpc: subscription /clock matched 0 of the 1 publishers in the graph']


def test_unmatched_links_is_empty_once_every_endpoint_has_matched_what_is_seen():
    links = {'/tse/extruder_sim': {('publisher', '/tse/drive/screw_speed'): 2},
             '/tse/mpc': {('subscription', '/tse/drive/screw_speed'): 1}}
    # a peer matched that the observer does not see yet is no reason to wait
    assert unmatched_links(links, ['/tse/extruder_sim', '/tse/mpc'],
                           _seen({'/tse/drive/screw_speed': 1}),
                           _seen({'/tse/drive/screw_speed': 1})) == []
