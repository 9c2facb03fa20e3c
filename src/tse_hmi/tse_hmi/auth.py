"""Users, roles, sessions and rate limits of the operator station (no ROS).

- Passwords are stored as salted scrypt hashes (``hashlib.scrypt``, n=2**14, r=8, p=1, 16-byte
  salt, 32-byte key), compared in constant time. There is no default user or password: a
  station without a users file does not start.
- Roles are ordered: ``viewer`` (read only) < ``operator`` (mode, set-points, manual values,
  acknowledge, recording, abort of an excitation, the MI loop's ``~/reset``) < ``engineer``
  (tuning parameters and the soft sensor's ``~/reset_bias`` too; :data:`PERMISSIONS` says
  why for the two resets).
- A session is a random token (the HttpOnly cookie) with its own CSRF token, an idle timeout
  and an absolute lifetime.
- Writes are rate-limited per user (token bucket); failed log-ins per remote address.
"""
from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import re
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = ['ROLES', 'PERMISSIONS', 'AuthError', 'hash_password', 'verify_password',
           'UserStore', 'Session', 'SessionStore', 'TokenBucket', 'RateLimiter', 'allowed']

ROLES = ('viewer', 'operator', 'engineer')

# action -> lowest role allowed
PERMISSIONS = {
    'mode': 'operator', 'setpoint': 'operator', 'manual': 'operator', 'ack': 'operator',
    'ack_all': 'operator', 'record': 'operator', 'abort_excitation': 'operator',
    'tune': 'engineer',
    # the MI loop's ~/reset clears its error memory (the next step has no proportional kick)
    # and the following check's timer: the operator's confirmation that the blend follows
    # again, like the MPC's ~/reset of a held measurement; it changes no setting
    'reset_controller': 'operator',
    # the soft sensor's ~/reset_bias throws away what the lab results taught it: the MI
    # estimate jumps by the bias (the MI loop in AUTO moves the blend on it) and stays off
    # until the next lab results; a calibration decision, like tuning
    'reset_bias': 'engineer',
}

_SCRYPT = {'n': 2 ** 14, 'r': 8, 'p': 1}
_USER_RE = re.compile(r'^[A-Za-z0-9_.-]{1,32}$')
MIN_PASSWORD = 8


class AuthError(ValueError):
    """A user-management or log-in input is invalid."""


def allowed(role: str, action: str) -> bool:
    """Whether ``role`` may perform ``action`` (unknown actions: never)."""
    need = PERMISSIONS.get(action)
    if need is None or role not in ROLES:
        return False
    return ROLES.index(role) >= ROLES.index(need)


def _b64(raw: bytes) -> str:
    return base64.b64encode(raw).decode('ascii')


def hash_password(password: str, salt: bytes | None = None) -> str:
    """``scrypt$n$r$p$salt$key`` (base64) of ``password``."""
    if not isinstance(password, str) or not password:
        raise AuthError('password must be a non-empty string')
    salt = salt if salt is not None else os.urandom(16)
    key = hashlib.scrypt(password.encode('utf-8'), salt=salt, dklen=32, maxmem=64 * 2 ** 20,
                         **_SCRYPT)
    return f'scrypt${_SCRYPT["n"]}${_SCRYPT["r"]}${_SCRYPT["p"]}${_b64(salt)}${_b64(key)}'


def verify_password(password: str, stored: str) -> bool:
    """Constant-time check of ``password`` against a :func:`hash_password` string."""
    try:
        scheme, n, r, p, salt, key = stored.split('$')
        if scheme != 'scrypt':
            return False
        want = base64.b64decode(key)
        got = hashlib.scrypt(password.encode('utf-8'), salt=base64.b64decode(salt),
                             n=int(n), r=int(r), p=int(p), dklen=len(want),
                             maxmem=64 * 2 ** 20)
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(want, got)


class UserStore:
    """Users in a JSON file ``{"users": {name: {"role": ..., "hash": ...}}}`` (mode 0600)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._users: dict[str, dict[str, str]] = {}
        self._lock = threading.Lock()
        if self.path.exists():
            self.load()

    def load(self) -> None:
        try:
            data = json.loads(self.path.read_text())
            users = data['users']
            if not isinstance(users, dict):
                raise TypeError('users must be an object')
            for name, rec in users.items():
                if rec.get('role') not in ROLES or not str(rec.get('hash', '')).startswith(
                        'scrypt$'):
                    raise ValueError(f'user {name!r}: bad role or hash')
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise AuthError(f'users file {self.path}: unreadable ({exc})') from None
        with self._lock:
            self._users = users

    def save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(self.path.suffix + '.tmp')
        fd = os.open(tmp, os.O_CREAT | os.O_TRUNC | os.O_WRONLY, 0o600)
        with os.fdopen(fd, 'w') as fh:
            json.dump({'users': self._users}, fh, indent=1, sort_keys=True)
        os.replace(tmp, self.path)

    def add(self, name: str, password: str, role: str, replace: bool = False) -> None:
        if not _USER_RE.match(name or ''):
            raise AuthError('user name: 1-32 characters of A-Z a-z 0-9 _ . -')
        if role not in ROLES:
            raise AuthError(f'role must be one of {list(ROLES)}, got {role!r}')
        if len(password) < MIN_PASSWORD:
            raise AuthError(f'password must have at least {MIN_PASSWORD} characters')
        with self._lock:
            if name in self._users and not replace:
                raise AuthError(f'user {name!r} exists (use --replace to change it)')
            self._users[name] = {'role': role, 'hash': hash_password(password)}
        self.save()

    def remove(self, name: str) -> None:
        with self._lock:
            if name not in self._users:
                raise AuthError(f'no user {name!r}')
            del self._users[name]
        self.save()

    def listing(self) -> list[tuple[str, str]]:
        with self._lock:
            return sorted((n, r['role']) for n, r in self._users.items())

    def __len__(self) -> int:
        return len(self._users)

    def authenticate(self, name: str, password: str) -> str | None:
        """The user's role when the password is right, else None (same cost either way)."""
        with self._lock:
            rec = self._users.get(name)
        if rec is None:
            hash_password(password or 'x', salt=b'\0' * 16)   # same cost as a real check
            return None
        return rec['role'] if verify_password(password, rec['hash']) else None


@dataclass
class Session:
    token: str
    csrf: str
    user: str
    role: str
    created: float
    last_seen: float


class SessionStore:
    """Sessions by token with an idle timeout and an absolute lifetime."""

    def __init__(self, idle_s: float = 1800.0, lifetime_s: float = 12 * 3600.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.idle_s, self.lifetime_s, self._clock = idle_s, lifetime_s, clock
        self._sessions: dict[str, Session] = {}
        self._lock = threading.Lock()

    def create(self, user: str, role: str) -> Session:
        now = self._clock()
        s = Session(secrets.token_urlsafe(32), secrets.token_urlsafe(32), user, role, now, now)
        with self._lock:
            self._sessions[s.token] = s
        return s

    def get(self, token: str | None) -> Session | None:
        """The live session of ``token`` (touching it), or None."""
        if not token:
            return None
        now = self._clock()
        with self._lock:
            s = self._sessions.get(token)
            if s is None:
                return None
            if now - s.last_seen > self.idle_s or now - s.created > self.lifetime_s:
                del self._sessions[token]
                return None
            s.last_seen = now
            return s

    def check_csrf(self, session: Session, token: str | None) -> bool:
        return bool(token) and hmac.compare_digest(session.csrf, token)

    def drop(self, token: str | None) -> None:
        with self._lock:
            self._sessions.pop(token or '', None)

    def drop_user(self, user: str) -> None:
        with self._lock:
            for k in [k for k, s in self._sessions.items() if s.user == user]:
                del self._sessions[k]


class TokenBucket:
    """``rate`` tokens per second up to ``burst``."""

    def __init__(self, rate: float, burst: float, now: float) -> None:
        self.rate, self.burst, self.tokens, self.t = rate, burst, burst, now

    def take(self, now: float) -> bool:
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class RateLimiter:
    """One :class:`TokenBucket` per key (user, remote address)."""

    def __init__(self, rate: float, burst: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not rate > 0 or not burst >= 1:
            raise ValueError('rate must be > 0 and burst >= 1')
        self.rate, self.burst, self._clock = rate, burst, clock
        self._buckets: dict[str, TokenBucket] = {}
        self._lock = threading.Lock()

    def allow(self, key: str) -> bool:
        now = self._clock()
        with self._lock:
            b = self._buckets.get(key)
            if b is None:
                b = self._buckets[key] = TokenBucket(self.rate, self.burst, now)
            return b.take(now)
