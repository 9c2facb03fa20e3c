"""ISA-18.2-style alarm states with acknowledge (no ROS).

Each alarm has a key (e.g. the diagnostics status name), a severity and a message. Its state
follows ISA-18.2's basic state machine:

=====================  ======================  =========================
state                  process condition       next
=====================  ======================  =========================
``normal``             not active              active -> ``unack_active``
``unack_active``       active, not acknowl.    ack -> ``ack_active``; clear -> ``unack_cleared``
``ack_active``         active, acknowledged    clear -> ``normal``
``unack_cleared``      returned, not acknowl.  ack -> ``normal``; active -> ``unack_active``
=====================  ======================  =========================

A rise of severity while ``ack_active`` re-annunciates (back to ``unack_active``).
"""
from __future__ import annotations

import threading
from dataclasses import asdict, dataclass

__all__ = ['AlarmState', 'Alarm', 'AlarmTable', 'SEVERITIES']

SEVERITIES = ('OK', 'WARN', 'ERROR', 'STALE')


class AlarmState:
    NORMAL = 'normal'
    UNACK_ACTIVE = 'unack_active'
    ACK_ACTIVE = 'ack_active'
    UNACK_CLEARED = 'unack_cleared'


@dataclass
class Alarm:
    """One alarm's current record (times in s of the caller's clock)."""

    key: str
    line: str
    state: str
    severity: str
    message: str
    since: float
    last_change: float
    acked_by: str = ''

    def to_dict(self) -> dict:
        return asdict(self)


class AlarmTable:
    """Alarms by key; :meth:`update` from the process, :meth:`acknowledge` by an operator."""

    def __init__(self) -> None:
        self._alarms: dict[str, Alarm] = {}
        self._lock = threading.Lock()

    def update(self, key: str, active: bool, severity: str, message: str, now: float,
               line: str = '') -> str | None:
        """Feed the current condition; return the new state when it changed."""
        if severity not in SEVERITIES:
            raise ValueError(f'severity must be one of {SEVERITIES}, got {severity!r}')
        with self._lock:
            a = self._alarms.get(key)
            if a is None:
                if not active:
                    return None
                a = Alarm(key, line, AlarmState.NORMAL, severity, message, now, now)
                self._alarms[key] = a
            old = a.state
            rank_up = SEVERITIES.index(severity) > SEVERITIES.index(a.severity)
            if active:
                if a.state in (AlarmState.NORMAL, AlarmState.UNACK_CLEARED):
                    a.state, a.since, a.acked_by = AlarmState.UNACK_ACTIVE, now, ''
                elif a.state == AlarmState.ACK_ACTIVE and rank_up:
                    a.state, a.acked_by = AlarmState.UNACK_ACTIVE, ''
                a.severity, a.message = severity, message
            else:
                if a.state == AlarmState.UNACK_ACTIVE:
                    a.state = AlarmState.UNACK_CLEARED
                elif a.state == AlarmState.ACK_ACTIVE:
                    a.state = AlarmState.NORMAL
                if a.state != AlarmState.NORMAL:
                    a.message = message or a.message
            if a.state != old:
                a.last_change = now
                return a.state
            return None

    def acknowledge(self, key: str, user: str, now: float) -> tuple[str, str]:
        """Acknowledge ``key``; return ``(old_state, new_state)``.

        Raises
        ------
        KeyError
            Unknown alarm.
        """
        with self._lock:
            a = self._alarms.get(key)
            if a is None:
                raise KeyError(f'unknown alarm {key!r}')
            old = a.state
            if a.state == AlarmState.UNACK_ACTIVE:
                a.state, a.acked_by = AlarmState.ACK_ACTIVE, user
            elif a.state == AlarmState.UNACK_CLEARED:
                a.state, a.acked_by = AlarmState.NORMAL, user
            if a.state != old:
                a.last_change = now
            return old, a.state

    def state(self, key: str) -> str:
        with self._lock:
            a = self._alarms.get(key)
            return a.state if a else AlarmState.NORMAL

    def listing(self, include_normal: bool = False) -> list[dict]:
        """Alarms to show: unacknowledged first, then by time (newest first)."""
        order = {AlarmState.UNACK_ACTIVE: 0, AlarmState.UNACK_CLEARED: 1,
                 AlarmState.ACK_ACTIVE: 2, AlarmState.NORMAL: 3}
        with self._lock:
            rows = [a.to_dict() for a in self._alarms.values()
                    if include_normal or a.state != AlarmState.NORMAL]
        rows.sort(key=lambda r: (order[r['state']], -r['last_change']))
        return rows
