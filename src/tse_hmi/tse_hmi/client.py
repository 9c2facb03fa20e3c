"""A small synchronous client of the station's HTTP / WebSocket API (tests and bench).

Wraps an ``aiohttp.ClientSession`` on its own event loop, keeping the session cookie
(``CookieJar(unsafe=True)``: the station listens on an IP address) and the CSRF token.
"""
from __future__ import annotations

import asyncio
import json
import time
from typing import Any

import aiohttp

__all__ = ['HmiClient', 'wait_for_update', 'signal_of', 'controller_of']


class HmiClient:
    def __init__(self, base_url: str) -> None:
        self.base = base_url.rstrip('/')
        self.loop = asyncio.new_event_loop()
        self.http = self.loop.run_until_complete(self._make())
        self.csrf: str | None = None
        self.ws: aiohttp.ClientWebSocketResponse | None = None
        self.last_set_cookie = ''

    async def _make(self) -> aiohttp.ClientSession:
        return aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True))

    def _run(self, coro):
        return self.loop.run_until_complete(coro)

    def request(self, method: str, path: str, *, data: bytes | str | None = None,
                json_body: Any = None, headers: dict | None = None,
                origin: str | None = 'own') -> tuple[int, Any, dict]:
        hdrs = dict(headers or {})
        if origin == 'own':
            hdrs.setdefault('Origin', self.base)
        elif origin:
            hdrs['Origin'] = origin
        if json_body is not None:
            data = json.dumps(json_body)
            hdrs.setdefault('Content-Type', 'application/json')

        async def go():
            async with self.http.request(method, self.base + path, data=data,
                                         headers=hdrs) as r:
                text = await r.text()
                try:
                    body = json.loads(text)
                except ValueError:
                    body = text
                return r.status, body, dict(r.headers)
        status, body, rh = self._run(go())
        if 'Set-Cookie' in rh:
            self.last_set_cookie = rh['Set-Cookie']
        return status, body, rh

    def login(self, user: str, password: str) -> int:
        status, body, _ = self.request('POST', '/api/login',
                                       json_body={'user': user, 'password': password})
        if status == 200:
            self.csrf = body['csrf']
        return status

    def action(self, payload: Any = None, *, raw: bytes | str | None = None,
               csrf: str | None | bool = True) -> tuple[int, Any]:
        headers = {'Content-Type': 'application/json'}
        token = self.csrf if csrf is True else (csrf or None)
        if token:
            headers['X-CSRF-Token'] = token
        data = raw if raw is not None else json.dumps(payload)
        status, body, _ = self.request('POST', '/api/action', data=data, headers=headers)
        return status, body

    def get_json(self, path: str) -> tuple[int, Any]:
        status, body, _ = self.request('GET', path, origin=None)
        return status, body

    def ws_connect(self, line: str = '', origin: str | None = 'own') -> int:
        """Open the push socket; return 101 on success or the HTTP status refused with."""
        hdrs = {'Origin': self.base if origin == 'own' else origin} if origin else {}
        url = self.base.replace('http', 'ws', 1) + '/ws' + (f'?line={line}' if line else '')
        try:
            self.ws = self._run(self.http.ws_connect(url, headers=hdrs))
        except aiohttp.WSServerHandshakeError as exc:
            return exc.status
        return 101

    def ws_recv(self, timeout_s: float = 5.0) -> dict:
        msg = self._run(self.ws.receive(timeout=timeout_s))
        if msg.type != aiohttp.WSMsgType.TEXT:
            raise ConnectionError(f'push socket closed ({msg.type})')
        return json.loads(msg.data)

    def ws_send(self, data: dict) -> None:
        self._run(self.ws.send_str(json.dumps(data)))

    def close(self) -> None:
        if self.ws is not None:
            self._run(self.ws.close())
        self._run(self.http.close())
        self.loop.close()


def wait_for_update(client, predicate, timeout_s: float = 20.0) -> dict:
    """Read pushed updates until ``predicate(update)``; return that update."""
    t0 = time.monotonic()
    while True:
        msg = client.ws_recv(timeout_s)
        if predicate(msg):
            return msg
        if time.monotonic() - t0 > timeout_s:
            raise TimeoutError('no matching update')


def signal_of(update: dict, topic: str) -> dict:
    return next(s for s in update['signals'] if s['topic'] == topic)


def controller_of(update: dict, name: str = 'mpc') -> dict | None:
    return next((c for c in update['controllers'] if c['name'] == name), None)
