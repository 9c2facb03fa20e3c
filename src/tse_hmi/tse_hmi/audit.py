"""Audit trail of operator actions (no ROS): JSON lines to a file and to a sink callback.

Every write the station receives is one record: who (user, role, remote address), what
(action, line, target), old -> new, accepted or rejected and why. The node passes a sink that
publishes the record on the line's ``events`` topic, so the bag holds it as well.
"""
from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ['AuditLog', 'AuditRecord']

AuditRecord = dict[str, Any]


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


class AuditLog:
    """Append-only audit log.

    Parameters
    ----------
    path : str or Path, optional
        JSON-lines file (created with mode 0600 if missing); None keeps records in memory only.
    sink : callable, optional
        Called with each record (a dict) after it is written.
    keep : int
        Records kept in memory for the page.
    clock : callable
        Wall clock (s since the epoch).
    """

    def __init__(self, path: str | Path | None = None,
                 sink: Callable[[AuditRecord], None] | None = None, keep: int = 500,
                 clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path) if path else None
        self._sink = sink
        self._clock = clock
        self._recent: deque[AuditRecord] = deque(maxlen=keep)
        self._lock = threading.Lock()
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_CREAT | os.O_APPEND | os.O_WRONLY, 0o600)
            os.close(fd)

    def record(self, *, user: str, role: str, action: str, line: str = '',
               target: str = '', old: Any = None, new: Any = None, accepted: bool,
               reason: str = '', remote: str = '') -> AuditRecord:
        """Write one record and return it."""
        rec: AuditRecord = {
            'time': self._clock(), 'kind': 'operator_action', 'source': 'hmi', 'user': user,
            'role': role, 'remote': remote, 'action': action, 'line': line, 'target': target,
            'old': _jsonable(old), 'new': _jsonable(new), 'accepted': bool(accepted),
            'reason': reason}
        text = json.dumps(rec, sort_keys=True)
        with self._lock:
            if self.path is not None:
                with open(self.path, 'a', encoding='utf-8') as fh:
                    fh.write(text + '\n')
                    fh.flush()
            self._recent.append(rec)
        if self._sink is not None:
            self._sink(rec)
        return rec

    def recent(self, n: int = 100) -> list[AuditRecord]:
        """The last ``n`` records, newest first."""
        with self._lock:
            return list(self._recent)[-n:][::-1]

    @staticmethod
    def read(path: str | Path) -> list[AuditRecord]:
        """Every record of a log file."""
        return [json.loads(line) for line in Path(path).read_text().splitlines() if line]
