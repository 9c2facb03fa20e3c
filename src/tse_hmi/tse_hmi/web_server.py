"""The station's HTTP / WebSocket server (aiohttp, own thread and event loop; no rclpy).

It serves the page and its vendored assets, logs users in and out, checks every write (session,
role, CSRF token, Origin, rate limit, :func:`tse_hmi.validation.parse_action`), audits it and
hands accepted actions to the backend (the ROS node), and pushes the backend's per-line
snapshot to every WebSocket client at each update tick.

The backend is any object with:

- ``lines() -> list[str]``, ``controllers() -> dict[str, list[str]]``
- ``snapshot_json(line) -> str`` (the cached push message of a line)
- ``history(line, span_s, period_s) -> dict`` (``t``, ``series`` and ``lab_points``: the lab
  results at their sample time, :mod:`tse_hmi.lab_points`), ``csv(line, span_s, period_s)
  -> str``
- ``execute(action, user) -> concurrent.futures.Future`` resolving to a dict
  ``{ok, message, old, new}``
"""
from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import math
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from tse_hmi.audit import AuditLog
from tse_hmi.auth import RateLimiter, SessionStore, UserStore, allowed
from tse_hmi.validation import ActionError, parse_action

__all__ = ['ServerConfig', 'HmiWebServer', 'COOKIE', 'is_loopback']

_logger = logging.getLogger(__name__)
COOKIE = 'tse_hmi_session'
STATIC = Path(__file__).resolve().parent / 'static'
_CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
        "img-src 'self' data: blob:; connect-src 'self'; frame-ancestors 'none'; "
        "base-uri 'none'; form-action 'self'")


def is_loopback(host: str) -> bool:
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class ServerConfig:
    host: str = '127.0.0.1'
    port: int = 8080
    tls_cert: str = ''
    tls_key: str = ''
    allowed_origins: list[str] = field(default_factory=list)
    writes_per_s: float = 2.0
    write_burst: float = 10.0
    action_timeout_s: float = 8.0

    def check(self) -> None:
        """Raise ValueError when the listening address is not allowed."""
        if bool(self.tls_cert) != bool(self.tls_key):
            raise ValueError('tls_cert and tls_key must be given together')
        for path in (self.tls_cert, self.tls_key):
            if path and not Path(path).is_file():
                raise ValueError(f'TLS file {path} does not exist')
        if not is_loopback(self.host) and not self.tls_cert:
            raise ValueError(f'host {self.host} is not a loopback address: listening on the '
                             'network needs TLS (parameters tls_cert and tls_key)')


class HmiWebServer:
    """aiohttp application on its own thread; :meth:`start`, :meth:`notify`, :meth:`stop`."""

    def __init__(self, backend: Any, config: ServerConfig, users: UserStore, audit: AuditLog,
                 sessions: SessionStore | None = None,
                 alarm_ack: Callable[[str, str], tuple[str, str]] | None = None) -> None:
        config.check()
        self.backend, self.config, self.users, self.audit = backend, config, users, audit
        self.sessions = sessions or SessionStore()
        self.writes = RateLimiter(config.writes_per_s, config.write_burst)
        self.logins = RateLimiter(0.5, 5.0)
        self._login_lock: dict[str, float] = {}
        self.port: int | None = None
        self.clients = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tick: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stopping = False

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self, timeout_s: float = 10.0) -> int:
        """Start listening; return the bound port (raise on failure)."""
        self._thread = threading.Thread(target=self._run, name='tse_hmi_http', daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError('HMI web server did not start')
        if self._error is not None:
            raise self._error
        return int(self.port)

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:   # reported to start()
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        loop.run_forever()
        loop.run_until_complete(self._runner.cleanup())
        loop.close()

    async def _serve(self) -> None:
        self._tick = asyncio.Event()
        app = web.Application(client_max_size=64 * 1024, middlewares=[self._headers])
        app.add_routes([
            web.get('/', self._index), web.get('/index.html', self._index),
            web.static('/static', STATIC, follow_symlinks=False),
            web.post('/api/login', self._login), web.post('/api/logout', self._logout),
            web.get('/api/session', self._session), web.get('/api/lines', self._lines),
            web.get('/api/history', self._history), web.get('/api/trend.csv', self._csv),
            web.get('/api/audit', self._audit), web.post('/api/action', self._action),
            web.get('/ws', self._ws),
        ])
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        ctx = None
        if self.config.tls_cert:
            ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            ctx.minimum_version = ssl.TLSVersion.TLSv1_2
            ctx.load_cert_chain(self.config.tls_cert, self.config.tls_key)
        site = web.TCPSite(self._runner, self.config.host, self.config.port, ssl_context=ctx)
        await site.start()
        self.port = site._server.sockets[0].getsockname()[1]

    def notify(self) -> None:
        """Wake every WebSocket client (called from the node's update tick, any thread)."""
        loop = self._loop
        if loop is not None and not self._stopping:
            try:
                loop.call_soon_threadsafe(self._on_tick)
            except RuntimeError:
                pass

    def _on_tick(self) -> None:
        old, self._tick = self._tick, asyncio.Event()
        old.set()

    def stop(self) -> None:
        self._stopping = True
        loop = self._loop
        if loop is not None and loop.is_running():
            loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    # -- helpers ------------------------------------------------------------------------------
    @web.middleware
    async def _headers(self, request: web.Request, handler):
        resp = await handler(request)
        resp.headers.setdefault('Content-Security-Policy', _CSP)
        resp.headers.setdefault('X-Content-Type-Options', 'nosniff')
        resp.headers.setdefault('X-Frame-Options', 'DENY')
        resp.headers.setdefault('Referrer-Policy', 'no-referrer')
        if request.path.startswith('/api/'):
            resp.headers.setdefault('Cache-Control', 'no-store')
        return resp

    def _origin_ok(self, request: web.Request) -> bool:
        origin = request.headers.get('Origin')
        if origin is None:
            return request.method == 'GET'
        scheme = 'https' if self.config.tls_cert else 'http'
        own = f'{scheme}://{request.host}'
        return origin == own or origin in self.config.allowed_origins

    def _current(self, request: web.Request):
        return self.sessions.get(request.cookies.get(COOKIE))

    def _require(self, request: web.Request):
        s = self._current(request)
        if s is None:
            raise web.HTTPUnauthorized(text=json.dumps({'ok': False, 'message': 'log in'}),
                                       content_type='application/json')
        return s

    @staticmethod
    def _json(data: Any, status: int = 200) -> web.Response:
        return web.json_response(data, status=status, dumps=lambda d: json.dumps(
            d, allow_nan=False, default=str))

    # -- pages and session --------------------------------------------------------------------
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / 'index.html')

    async def _login(self, request: web.Request) -> web.Response:
        remote = request.remote or ''
        if not self._origin_ok(request):
            return self._json({'ok': False, 'message': 'cross-origin log-in refused'}, 403)
        try:
            data = await request.json()
            user, password = data['user'], data['password']
            if not isinstance(user, str) or not isinstance(password, str):
                raise TypeError
        except (ValueError, KeyError, TypeError):
            return self._json({'ok': False, 'message': 'expected {"user", "password"}'}, 400)
        now = time.monotonic()
        if self._login_lock.get(remote, 0.0) > now:
            return self._json({'ok': False, 'message': 'too many failed log-ins: wait'}, 429)
        loop = asyncio.get_running_loop()
        role = await loop.run_in_executor(None, self.users.authenticate, user, password)
        if role is None:
            if not self.logins.allow(remote):    # failures only: 5 in a burst, then 1 per 2 s
                self._login_lock[remote] = time.monotonic() + 2.0
            self.audit.record(user=user[:32], role='', action='login', accepted=False,
                              reason='wrong user or password', remote=remote)
            return self._json({'ok': False, 'message': 'wrong user or password'}, 401)
        s = self.sessions.create(user, role)
        self.audit.record(user=user, role=role, action='login', accepted=True, remote=remote)
        resp = self._json({'ok': True, 'user': user, 'role': role, 'csrf': s.csrf})
        resp.set_cookie(COOKIE, s.token, httponly=True, samesite='Strict', path='/',
                        secure=bool(self.config.tls_cert))
        return resp

    async def _logout(self, request: web.Request) -> web.Response:
        s = self._current(request)
        if s is not None:
            if not self.sessions.check_csrf(s, request.headers.get('X-CSRF-Token')):
                return self._json({'ok': False, 'message': 'missing or wrong CSRF token'}, 403)
            self.sessions.drop(s.token)
            self.audit.record(user=s.user, role=s.role, action='logout', accepted=True,
                              remote=request.remote or '')
        resp = self._json({'ok': True})
        resp.del_cookie(COOKIE, path='/')
        return resp

    async def _session(self, request: web.Request) -> web.Response:
        s = self._require(request)
        return self._json({'ok': True, 'user': s.user, 'role': s.role, 'csrf': s.csrf})

    async def _lines(self, request: web.Request) -> web.Response:
        self._require(request)
        return self._json({'lines': self.backend.lines(),
                           'controllers': self.backend.controllers()})

    def _window_args(self, request: web.Request) -> tuple[str, float, float]:
        q = request.query
        line = q.get('line', '')
        if line not in self.backend.lines():
            raise web.HTTPNotFound(text=f'unknown line {line!r}')
        try:
            span = float(q.get('span', '600'))
            period = float(q.get('period', '0'))
        except ValueError:
            raise web.HTTPBadRequest(text='span and period must be numbers') from None
        if not (math.isfinite(span) and 1.0 <= span <= 86400.0 and math.isfinite(period)
                and 0.0 <= period <= 3600.0):
            raise web.HTTPBadRequest(text='span in [1, 86400] s, period in [0, 3600] s')
        return line, span, period

    async def _history(self, request: web.Request) -> web.Response:
        self._require(request)
        line, span, period = self._window_args(request)
        return self._json(self.backend.history(line, span, period))

    async def _csv(self, request: web.Request) -> web.Response:
        """The shown window as CSV; ``from`` and ``to`` (s, the trend's time axis) narrow it
        to a zoomed chart's range."""
        self._require(request)
        line, span, period = self._window_args(request)
        q = request.query
        between = None
        if 'from' in q or 'to' in q:
            try:
                between = (float(q['from']), float(q['to']))
            except (KeyError, ValueError):
                raise web.HTTPBadRequest(text='from and to must both be numbers') from None
            if not (math.isfinite(between[0]) and math.isfinite(between[1])
                    and between[0] < between[1]):
                raise web.HTTPBadRequest(text='from and to must be finite with from < to')
        name = line.strip('/').replace('/', '_') or 'line'
        return web.Response(text=self.backend.csv(line, span, period, between),
                            content_type='text/csv',
                            headers={'Content-Disposition':
                                     f'attachment; filename="{name}_trend.csv"'})

    async def _audit(self, request: web.Request) -> web.Response:
        self._require(request)
        return self._json({'records': self.audit.recent(100)})

    # -- writes -------------------------------------------------------------------------------
    async def _action(self, request: web.Request) -> web.Response:
        s = self._require(request)
        remote = request.remote or ''
        body = await request.read()
        summary = body[:200].decode('utf-8', 'replace')

        def refuse(status: int, message: str, action: str = 'write', line: str = '',
                   target: str = '', new: Any = None) -> web.Response:
            self.audit.record(user=s.user, role=s.role, action=action, line=line,
                              target=target, new=new if new is not None else summary,
                              accepted=False, reason=message, remote=remote)
            return self._json({'ok': False, 'message': message}, status)

        if not self._origin_ok(request):
            return refuse(403, 'cross-origin write refused')
        if not self.sessions.check_csrf(s, request.headers.get('X-CSRF-Token')):
            return refuse(403, 'missing or wrong CSRF token')
        if not self.writes.allow(s.user):
            return refuse(429, 'too many writes: slow down')
        try:
            action = parse_action(body, set(self.backend.lines()), self.backend.controllers())
        except ActionError as exc:
            return refuse(exc.status, str(exc))
        if not allowed(s.role, action.action):
            return refuse(403, f'role {s.role} may not {action.action}', action.action,
                          action.line, action.target(), action.value)
        try:
            fut = self.backend.execute(action, s.user)
            result = await asyncio.wait_for(asyncio.wrap_future(fut),
                                            self.config.action_timeout_s)
        except asyncio.TimeoutError:
            result = {'ok': False, 'message': 'no answer from the line in time', 'old': None}
        except Exception as exc:   # a backend failure is the operator's answer, not a crash
            _logger.exception('action failed')
            result = {'ok': False, 'message': f'internal error: {exc}', 'old': None}
        self.audit.record(user=s.user, role=s.role, action=action.action, line=action.line,
                          target=action.target(), old=result.get('old'),
                          new=result.get('new', action.value), accepted=bool(result['ok']),
                          reason=result['message'], remote=remote)
        return self._json({'ok': bool(result['ok']), 'message': result['message'],
                           'old': result.get('old'), 'new': result.get('new', action.value)},
                          200 if result['ok'] else 409)

    # -- push ---------------------------------------------------------------------------------
    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not self._origin_ok(request) or request.headers.get('Origin') is None:
            return web.Response(status=403, text='WebSocket Origin refused')
        s = self._require(request)
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=4096)
        await ws.prepare(request)
        self.clients += 1
        lines = self.backend.lines()
        default = '/tse' if '/tse' in lines else (lines[0] if lines else '')
        state = {'line': request.query.get('line') or default}

        async def reader() -> None:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    data = json.loads(msg.data)
                    line = data.get('line')
                except (ValueError, AttributeError):
                    continue
                if isinstance(line, str) and line in self.backend.lines():
                    state['line'] = line

        task = asyncio.create_task(reader())
        try:
            while not ws.closed and not task.done():
                if self.sessions.get(s.token) is None:
                    await ws.close(message=b'session ended')
                    break
                tick = self._tick
                text = self.backend.snapshot_json(state['line'])
                if text:
                    await ws.send_str(text)
                await tick.wait()
        except (ConnectionResetError, RuntimeError):
            pass
        finally:
            task.cancel()
            self.clients -= 1
        return ws
