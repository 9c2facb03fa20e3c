"""ISA-18.2 alarm states."""
from __future__ import annotations

import pytest

from tse_hmi.alarms import AlarmState as S, AlarmTable


def test_full_cycle_ack_while_active():
    t = AlarmTable()
    assert t.update('a', False, 'OK', 'fine', 0.0) is None
    assert t.state('a') == S.NORMAL
    assert t.update('a', True, 'ERROR', 'broken', 1.0) == S.UNACK_ACTIVE
    assert t.update('a', True, 'ERROR', 'broken', 2.0) is None
    assert t.acknowledge('a', 'op', 3.0) == (S.UNACK_ACTIVE, S.ACK_ACTIVE)
    assert t.update('a', False, 'OK', 'fine', 4.0) == S.NORMAL
    assert t.listing() == []
    assert t.listing(include_normal=True)[0]['acked_by'] == 'op'


def test_return_before_ack_needs_ack():
    t = AlarmTable()
    t.update('a', True, 'WARN', 'high', 1.0, line='/tse')
    assert t.update('a', False, 'OK', 'ok', 2.0) == S.UNACK_CLEARED
    row = t.listing()[0]
    assert row['state'] == S.UNACK_CLEARED and row['line'] == '/tse'
    assert t.update('a', True, 'WARN', 'high again', 3.0) == S.UNACK_ACTIVE
    t.update('a', False, 'OK', 'ok', 4.0)
    assert t.acknowledge('a', 'op', 5.0) == (S.UNACK_CLEARED, S.NORMAL)


def test_severity_rise_reannunciates_and_ordering():
    t = AlarmTable()
    t.update('a', True, 'WARN', 'w', 1.0)
    t.acknowledge('a', 'op', 1.5)
    assert t.update('a', True, 'WARN', 'w', 2.0) is None
    assert t.update('a', True, 'ERROR', 'e', 3.0) == S.UNACK_ACTIVE
    t.update('b', True, 'WARN', 'w', 4.0)
    t.acknowledge('b', 'op', 4.5)
    t.update('c', True, 'ERROR', 'e', 5.0)
    assert [r['key'] for r in t.listing()] == ['c', 'a', 'b']


def test_errors():
    t = AlarmTable()
    with pytest.raises(KeyError, match='unknown alarm'):
        t.acknowledge('x', 'op', 0.0)
    with pytest.raises(ValueError, match='severity'):
        t.update('x', True, 'BAD', '', 0.0)
    t.update('a', True, 'WARN', 'w', 1.0)
    t.acknowledge('a', 'op', 2.0)
    assert t.acknowledge('a', 'op', 3.0) == (S.ACK_ACTIVE, S.ACK_ACTIVE)
