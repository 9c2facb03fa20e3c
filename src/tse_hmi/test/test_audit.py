"""Audit log: file, sink, memory."""
from __future__ import annotations

import math
import stat

from tse_hmi.audit import AuditLog


def test_records_go_to_file_sink_and_memory(tmp_path):
    seen = []
    path = tmp_path / 'sub' / 'audit.jsonl'
    log = AuditLog(path, sink=seen.append, keep=3, clock=lambda: 100.0)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    log.record(user='anna', role='operator', action='setpoint', line='/tse',
               target='mpc/setpoint.melt_temperature', old=211.0, new=212.0, accepted=True,
               remote='127.0.0.1')
    log.record(user='bob', role='viewer', action='mode', new=True, accepted=False,
               reason='role viewer may not mode')
    log.record(user='anna', role='operator', action='manual', new=math.nan, accepted=False,
               reason='NaN')
    log.record(user='anna', role='operator', action='ack', accepted=True)
    rows = AuditLog.read(path)
    assert len(rows) == 4 and len(seen) == 4
    assert rows[0] == {'time': 100.0, 'kind': 'operator_action', 'source': 'hmi',
                       'user': 'anna', 'role': 'operator', 'remote': '127.0.0.1',
                       'action': 'setpoint', 'line': '/tse',
                       'target': 'mpc/setpoint.melt_temperature', 'old': 211.0, 'new': 212.0,
                       'accepted': True, 'reason': ''}
    assert rows[2]['new'] == 'nan'
    assert [r['action'] for r in log.recent()] == ['ack', 'manual', 'mode']
    again = AuditLog(path)
    again.record(user='c', role='engineer', action='tune', accepted=True)
    assert len(AuditLog.read(path)) == 5


def test_memory_only():
    log = AuditLog(None)
    log.record(user='a', role='viewer', action='login', accepted=False, reason='wrong')
    assert log.recent(1)[0]['reason'] == 'wrong'
