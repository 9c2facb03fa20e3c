"""The page in real headless Chromium (DevTools protocol) against the real node graph.

Log in, see T_m update, MANUAL -> AUTO -> MANUAL, change the T_m set-point and read it back from
the MPC node, the MPC's rejection reason for an out-of-range value, a viewer's write refused,
a reload that keeps the session; screenshots into docs/figures.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from tse_hmi.cdp import Chromium, chromium_path

FIGURES = Path(__file__).resolve().parents[3] / 'docs' / 'figures'
SP = 'setpoint.melt_temperature'

pytestmark = pytest.mark.skipif(chromium_path() is None, reason='chromium not installed: '
                                'scripts/setup_env.sh installs it as root')


@pytest.fixture(scope='module')
def browser():
    b = Chromium()
    yield b
    b.close()


def login(page, url, user, password):
    page.navigate(url + '/')
    page.wait_for("!document.getElementById('login-view').classList.contains('hidden') || "
                  "!document.getElementById('app-view').classList.contains('hidden')", 10.0)
    page.fill('user', user)
    page.fill('password', password)
    page.click('login-btn')
    page.wait_for("!document.getElementById('app-view').classList.contains('hidden')", 10.0,
                  'logged-in view')


def tm_text(page):
    return page.evaluate("document.getElementById('big-tm').textContent")


def last_action(page):
    return page.evaluate('window.__hmi.actions.length ? '
                         'window.__hmi.actions[window.__hmi.actions.length - 1] : null')


def act_and_wait(page, button_id):
    n = page.evaluate('window.__hmi.actions.length')
    page.click(button_id)
    page.wait_for(f'window.__hmi.actions.length > {n}', 15.0, f'answer to {button_id}')
    return last_action(page)


def mode_shown(page):
    return page.evaluate("document.getElementById('mode').textContent")


def test_operator_session_in_a_real_browser(browser, ready_line, users):
    page = browser.new_page()
    url = ready_line.url
    page.navigate(url + '/')
    page.wait_for("!document.getElementById('login-view').classList.contains('hidden')", 10.0)
    page.fill('user', 'op')
    page.fill('password', 'not-the-password')
    page.click('login-btn')
    page.wait_for("document.getElementById('login-msg').textContent.includes('wrong')", 10.0)
    login(page, url, 'op', users['op'][0])
    # T_m is live: the shown value changes and updates arrive at about 10 Hz
    page.wait_for("window.__hmi.updates > 3 && document.getElementById('big-tm').textContent "
                  "!== '—'", 15.0, 'T_m shown')
    n0 = page.evaluate('window.__hmi.seen.length')
    first = page.evaluate('window.__hmi.seen[window.__hmi.seen.length - 1][0]')
    page.wait_for(f'window.__hmi.seen.length > {n0 + 10} && window.__hmi.seen.some('
                  f'(s, i) => i >= {n0} && s[0] !== {first})', 10.0, 'T_m updating')
    assert 150.0 < float(tm_text(page)) < 300.0
    page.wait_for("document.querySelector('#signals tr[data-topic=\"die/melt_temperature\"] "
                  ".q').textContent === 'fresh'", 5.0)
    page.screenshot(FIGURES / 'hmi_overview.png')
    # nothing was loaded from outside the node
    assert page.evaluate("performance.getEntriesByType('resource').every("
                         "e => e.name.startsWith(location.origin))") is True

    # faceplate: MANUAL -> AUTO -> MANUAL through the MPC's ~/enable, its answer shown
    page.evaluate("document.querySelector('[data-tab=controller]').click()")
    page.wait_for("document.getElementById('ctrl').value === 'mpc'", 10.0)
    # the melt-loop faceplate: the melt-index section (quality_controller) stays hidden
    assert page.evaluate("document.getElementById('fp-quality').classList.contains('hidden') "
                         "&& !document.getElementById('fp-melt').classList.contains('hidden')")
    res = act_and_wait(page, 'btn-auto')
    assert res['ok'] and 'AUTO' in res['text'], res
    page.wait_for("document.getElementById('mode').textContent === 'AUTO'", 10.0)
    page.wait_for("document.getElementById('ctrl-answer').textContent.startsWith('accepted')",
                  5.0)
    res = act_and_wait(page, 'btn-manual')
    assert res['ok'] and res['text'] == 'MANUAL', res
    page.wait_for("document.getElementById('mode').textContent === 'MANUAL'", 10.0)

    # set-point T_m: read back from the MPC node's parameter, and shown on the page
    page.fill('sp-tm', '212.4')
    res = act_and_wait(page, 'sp-tm-btn')
    assert res['ok'], res
    assert ready_line.test.get_parameters('/tse/mpc', [SP])[0] == pytest.approx(212.4)
    page.wait_for("document.getElementById('sp-tm-cur').textContent === '212.40'", 10.0)
    # out of range: the MPC node's own rejection reason on the page
    page.fill('sp-tm', '420')
    res = act_and_wait(page, 'sp-tm-btn')
    assert not res['ok'] and 'mpc refused' in res['text'] and 'out of range' in res['text']
    assert 'out of range' in page.evaluate("document.getElementById('action-msg').textContent")
    assert ready_line.test.get_parameters('/tse/mpc', [SP])[0] == pytest.approx(212.4)
    page.screenshot(FIGURES / 'hmi_faceplate.png')
    # NaN typed into the page never leaves it; a forged NaN body is refused by the server
    page.fill('sp-tm', 'NaN')
    res = act_and_wait(page, 'sp-tm-btn')
    assert not res['ok'] and 'finite' in res['text']
    r = page.evaluate("window.__hmiAct({action: 'setpoint', line: '/tse', controller: 'mpc', "
                      "name: 'setpoint.melt_temperature', value: 1e300}).then(r => r.status)")
    assert r == 400

    # a reload keeps the session (HttpOnly cookie, not readable by the page)
    assert 'tse_hmi_session' not in page.evaluate('document.cookie')
    page.reload()
    page.wait_for("!document.getElementById('app-view').classList.contains('hidden') && "
                  "window.__hmi.updates > 2", 10.0, 'session kept over reload')
    assert page.evaluate("document.getElementById('who').textContent") == 'op (operator)'

    # trends: charts drawn from history and live frames; screenshot
    page.evaluate("document.querySelector('[data-tab=trends]').click()")
    page.evaluate("document.getElementById('window').value = '60'; "
                  "document.getElementById('window').dispatchEvent(new Event('change'))")
    page.wait_for("document.querySelectorAll('#charts .uplot').length >= 6", 10.0)
    page.wait_for("window.__hmi.lastMessage && document.querySelectorAll('#charts canvas')"
                  ".length >= 6", 5.0)
    page.wait_for('window.__hmi.updates > 40', 15.0)
    titles = page.evaluate("Array.from(document.querySelectorAll('#charts h4'))"
                           ".map(h => h.textContent)")
    assert any(t.startswith('melt index') for t in titles) and 'blend [HDPE1 mass fraction]' \
        in titles, titles
    page.screenshot(FIGURES / 'hmi_trends.png')
    ready_line.test.set_parameters('/tse/mpc', {SP: 211.0})


def test_viewer_is_read_only_in_the_browser(browser, ready_line, users):
    page = browser.new_page()
    login(page, ready_line.url, 'vi', users['vi'][0])
    page.wait_for('window.__hmi.updates > 2', 10.0)
    assert page.evaluate("document.getElementById('btn-auto').disabled") is True
    before = ready_line.test.get_parameters('/tse/mpc', [SP])[0]
    # even a forged request from the viewer's page is refused and changes nothing
    status = page.evaluate("window.__hmiAct({action: 'setpoint', line: '/tse', "
                           f"controller: 'mpc', name: '{SP}', value: {before + 2}}})"
                           '.then(r => r.status)')
    assert status == 403
    res = last_action(page)
    assert not res['ok'] and 'may not setpoint' in res['text']
    assert ready_line.test.get_parameters('/tse/mpc', [SP])[0] == before
    audit = page.evaluate("fetch('/api/audit').then(r => r.json())")
    assert any(r['user'] == 'vi' and not r['accepted'] for r in audit['records'])
    assert json.dumps(audit)
