"""Headless Chromium driven over the DevTools protocol (aiohttp WebSocket; no Selenium).

Used by the browser tests and ``bench/bench_hmi.py``. Chromium is Debian's ``chromium``; it
starts with a fresh profile and every background service off (this machine's network refuses
them), ``--remote-debugging-port=0`` and the port read from ``DevToolsActivePort``.
"""
from __future__ import annotations

import asyncio
import base64
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import aiohttp

__all__ = ['Chromium', 'CdpPage', 'CdpError', 'chromium_path']

FLAGS = ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
         '--disable-background-networking', '--disable-component-update', '--disable-sync',
         '--disable-default-apps', '--disable-extensions', '--mute-audio',
         '--password-store=basic', '--remote-debugging-address=127.0.0.1',
         '--remote-debugging-port=0', '--window-size=1400,1000']


class CdpError(RuntimeError):
    """A DevTools command failed or a wait timed out."""


def chromium_path() -> str | None:
    for name in ('chromium', 'chromium-browser', 'google-chrome'):
        path = shutil.which(name)
        if path:
            return path
    return None


class Chromium:
    """One headless browser process with its own profile directory."""

    def __init__(self, timeout_s: float = 20.0) -> None:
        exe = chromium_path()
        if exe is None:
            raise CdpError('chromium not installed (apt-get install chromium chromium-driver; '
                           'scripts/setup_env.sh does it as root)')
        self.profile = tempfile.mkdtemp(prefix='tse_hmi_chromium_')
        self.proc = subprocess.Popen([exe, *FLAGS, f'--user-data-dir={self.profile}',
                                      'about:blank'], stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)
        port_file = Path(self.profile) / 'DevToolsActivePort'
        t0 = time.monotonic()
        while not (port_file.exists() and len(port_file.read_text().splitlines()) >= 2):
            if self.proc.poll() is not None:
                raise CdpError(f'chromium exited with {self.proc.returncode}')
            if time.monotonic() - t0 > timeout_s:
                self.close()
                raise CdpError('chromium did not open its DevTools port')
            time.sleep(0.05)
        self.port = int(port_file.read_text().splitlines()[0])
        self._browser_path = port_file.read_text().splitlines()[1]
        self.loop = asyncio.new_event_loop()
        self._http = self.loop.run_until_complete(self._session())
        self.pages: list[CdpPage] = []

    async def _session(self) -> aiohttp.ClientSession:
        return aiohttp.ClientSession()

    def new_page(self) -> CdpPage:
        """A new tab in its own browser context (own cookies: a separate user)."""
        async def make() -> str:
            async with self._http.ws_connect(
                    f'ws://127.0.0.1:{self.port}{self._browser_path}') as ws:
                async def call(mid: int, method: str, **params: Any) -> dict:
                    await ws.send_str(json.dumps({'id': mid, 'method': method,
                                                  'params': params}))
                    while True:
                        data = json.loads((await ws.receive(timeout=20.0)).data)
                        if data.get('id') == mid:
                            if 'error' in data:
                                raise CdpError(f'{method}: {data["error"]}')
                            return data['result']
                ctx = (await call(1, 'Target.createBrowserContext'))['browserContextId']
                target = await call(2, 'Target.createTarget', url='about:blank',
                                    browserContextId=ctx)
                return f'ws://127.0.0.1:{self.port}/devtools/page/{target["targetId"]}'
        page = CdpPage(self, self.loop.run_until_complete(make()))
        self.pages.append(page)
        return page

    def close(self) -> None:
        for page in getattr(self, 'pages', []):
            page.close()
        if getattr(self, '_http', None) is not None:
            self.loop.run_until_complete(self._http.close())
            self._http = None
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.proc.wait(timeout=5)
        if getattr(self, 'loop', None) is not None and not self.loop.is_closed():
            self.loop.close()
        shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class CdpPage:
    """A tab: send commands, evaluate JavaScript, wait for conditions, take screenshots."""

    def __init__(self, browser: Chromium, ws_url: str) -> None:
        self.browser = browser
        self._id = 0
        self.ws = browser.loop.run_until_complete(
            browser._http.ws_connect(ws_url, max_msg_size=64 * 2 ** 20))
        self.send('Page.enable')
        self.send('Runtime.enable')
        self.send('Emulation.setDeviceMetricsOverride', width=1400, height=1000,
                  deviceScaleFactor=1, mobile=False)

    def send(self, method: str, timeout_s: float = 30.0, **params: Any) -> dict:
        self._id += 1
        mid = self._id

        async def go() -> dict:
            await self.ws.send_str(json.dumps({'id': mid, 'method': method, 'params': params}))
            while True:
                msg = await self.ws.receive(timeout=timeout_s)
                if msg.type != aiohttp.WSMsgType.TEXT:
                    raise CdpError(f'DevTools connection closed during {method}')
                data = json.loads(msg.data)
                if data.get('id') == mid:
                    if 'error' in data:
                        raise CdpError(f'{method}: {data["error"]}')
                    return data.get('result', {})
        return self.browser.loop.run_until_complete(go())

    def evaluate(self, expression: str, timeout_s: float = 30.0) -> Any:
        """Value of a JavaScript expression (promises awaited)."""
        res = self.send('Runtime.evaluate', timeout_s=timeout_s, expression=expression,
                        returnByValue=True, awaitPromise=True)
        if 'exceptionDetails' in res:
            raise CdpError(f'JavaScript error in {expression[:80]!r}: '
                           f'{res["exceptionDetails"].get("exception", {}).get("description")}')
        return res.get('result', {}).get('value')

    def navigate(self, url: str) -> None:
        self.send('Page.navigate', url=url)
        self.wait_for("document.readyState === 'complete'", 20.0, 'page load')

    def reload(self) -> None:
        self.send('Page.reload', ignoreCache=True)
        time.sleep(0.05)
        self.wait_for("document.readyState === 'complete'", 20.0, 'page reload')

    def wait_for(self, expression: str, timeout_s: float = 10.0, what: str = '') -> Any:
        """Poll ``expression`` until truthy; return its value."""
        t0 = time.monotonic()
        while True:
            try:
                value = self.evaluate(expression)
            except CdpError:
                value = None
            if value:
                return value
            if time.monotonic() - t0 > timeout_s:
                raise CdpError(f'{what or expression} not true within {timeout_s} s')
            time.sleep(0.05)

    def click(self, element_id: str) -> None:
        self.evaluate(f'document.getElementById({json.dumps(element_id)}).click()')

    def fill(self, element_id: str, value: str) -> None:
        self.evaluate(f'(() => {{ const e = document.getElementById({json.dumps(element_id)}); '
                      f'e.value = {json.dumps(value)}; '
                      "e.dispatchEvent(new Event('input', {bubbles: true})); })()")

    def drag(self, x0: float, y0: float, x1: float, y1: float, steps: int = 8) -> None:
        """Press the left mouse button at (x0, y0) CSS px, move to (x1, y1), release: real
        input events, as a hand on the mouse makes them."""
        self.send('Input.dispatchMouseEvent', type='mouseMoved', x=x0, y=y0)
        self.send('Input.dispatchMouseEvent', type='mousePressed', x=x0, y=y0,
                  button='left', buttons=1, clickCount=1)
        for i in range(1, steps + 1):
            f = i / steps
            self.send('Input.dispatchMouseEvent', type='mouseMoved', x=x0 + f * (x1 - x0),
                      y=y0 + f * (y1 - y0), button='left', buttons=1)
        self.send('Input.dispatchMouseEvent', type='mouseReleased', x=x1, y=y1,
                  button='left', buttons=0, clickCount=1)

    def screenshot(self, path: str | Path) -> Path:
        data = self.send('Page.captureScreenshot', format='png')['data']
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))
        return path

    def js_heap_bytes(self, gc: bool = True) -> int:
        """Used JS heap of the page (after a forced garbage collection when ``gc``)."""
        if gc:
            self.send('HeapProfiler.collectGarbage')
        return int(self.send('Runtime.getHeapUsage')['usedSize'])

    def close(self) -> None:
        if self.ws is not None and not self.ws.closed:
            self.browser.loop.run_until_complete(self.ws.close())
        self.ws = None
