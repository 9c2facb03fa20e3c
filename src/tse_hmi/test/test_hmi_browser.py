"""The page in real headless Chromium (DevTools protocol) against the real node graph.

Log in, see T_m update, MANUAL -> AUTO -> MANUAL, change the T_m set-point and read it back from
the MPC node, the MPC's rejection reason for an out-of-range value, a viewer's write refused,
a reload that keeps the session; screenshots into docs/figures. Last, with the melt-index
controller running: its faceplate's grade-change switch, reset and a lab point at its sample
time on the MI chart.
"""
from __future__ import annotations

import json
import uuid
from pathlib import Path

import pytest
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from tse_bringup.lab_result import LAB_RESULT_LABEL
from tse_bringup.qos import LATCHED_QOS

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


def test_zoomed_trend_exports_what_it_shows_and_weights_chart_follows_the_scheduler(
        browser, ready_line, users):
    """Drag-zoom the T_m chart with real mouse events, export CSV: only the zoomed range.
    Then a scheduler's weights appear as their own chart, labelled as the scheduler says."""
    page = browser.new_page()
    login(page, ready_line.url, 'vi', users['vi'][0])
    page.evaluate("document.querySelector('[data-tab=trends]').click()")
    page.evaluate("document.getElementById('window').value = '60'; "
                  "document.getElementById('window').dispatchEvent(new Event('change'))")
    page.wait_for("document.querySelectorAll('#charts .uplot').length >= 6 && "
                  "window.__hmi.updates > 60", 20.0, 'trends with 6 s of frames')
    box = page.evaluate("(() => { const r = document.querySelector('#charts .chart .u-over')"
                        ".getBoundingClientRect(); return [r.left, r.top, r.width, r.height]; "
                        "})()")
    left, top, width, height = box
    page.drag(left + 0.3 * width, top + 0.5 * height, left + 0.6 * width, top + 0.5 * height)
    page.click('csv-btn')
    href = page.evaluate('window.__hmi.csvHref')
    assert '&from=' in href and '&to=' in href, href
    text = page.evaluate(f'fetch({json.dumps(href)}).then(r => r.text())')
    whole = page.evaluate("fetch(window.__hmi.csvHref.split('&from=')[0]).then(r => r.text())")
    lo, hi = (float(href.split('&from=')[1].split('&')[0]),
              float(href.split('&to=')[1].split('&')[0]))
    rows = [float(r.split(',')[0]) for r in text.splitlines()[1:]]
    whole_rows = whole.splitlines()[1:]
    assert rows and lo - 1e-3 <= min(rows) and max(rows) <= hi + 1e-3, (lo, hi, rows[:3])
    # 30 % of the plot width of a 60 s window (the history may hold less at start)
    assert 0.15 * len(whole_rows) < len(rows) < 0.5 * len(whole_rows), (len(rows),
                                                                       len(whole_rows))
    # a double-click ends the zoom: the export is the window again
    page.evaluate("document.querySelector('#charts .chart').dispatchEvent("
                  "new MouseEvent('dblclick', {bubbles: true}))")
    page.click('csv-btn')
    assert '&from=' not in page.evaluate('window.__hmi.csvHref')

    # regime weights: hidden without a scheduler, shown with its labels while one publishes
    hidden = "document.querySelector('#charts .chart[data-weights]').classList.contains('hidden')"
    assert page.evaluate(hidden) is True
    pub = ready_line.test.node.create_publisher(Float64MultiArray, '/tse/scheduler/weights', 10)
    try:
        msg = Float64MultiArray(data=[0.25, 0.75])
        msg.layout.dim.append(MultiArrayDimension(label='N=100 rpm,N=160 rpm', size=2,
                                                  stride=2))

        def shown() -> bool:
            pub.publish(msg)
            ready_line.test.spin(0.1)
            return page.evaluate(f'!({hidden})')
        ready_line.test.wait_until(shown, 15.0, what='weights chart shown')
        labels = page.evaluate("Array.from(document.querySelectorAll("
                               "'#charts .chart[data-weights] .u-legend .u-label'))"
                               ".map(e => e.textContent)")
        assert labels[1:3] == ['N=100 rpm', 'N=160 rpm'], labels
        # only the scheduler's two regimes in the legend, and the chart as wide as the others
        assert page.evaluate("Array.from(document.querySelectorAll('#charts .chart[data-weights]"
                             " .u-legend .u-series')).slice(1).filter(r => r.style.display !== "
                             "'none').length") == 2
        widths = page.evaluate("Array.from(document.querySelectorAll('#charts .chart .uplot'))"
                               ".map(e => e.getBoundingClientRect().width)")
        assert min(widths) > 0.9 * max(widths), widths
        ready_line.test.wait_until(lambda: shown() and page.evaluate(
            "window.__hmi.lastMessage.frame.values['h.1'] === 0.75"), 10.0, 'h2 in the frames')
        page.evaluate("document.querySelector('#charts .chart[data-weights]').scrollIntoView()")
        page.screenshot(FIGURES / 'hmi_weights.png')
    finally:
        ready_line.test.node.destroy_publisher(pub)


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



def test_event_list_shows_simulator_timing_as_one_counted_line(browser, ready_line, users):
    """The Alarms tab: records of category timing are one grey line per kind with the count,
    the plant's events stay listed beside it (kinds of this test's own: the line's simulator
    reports real stalls under load)."""
    tag = uuid.uuid4().hex[:8]
    test = ready_line.test
    pub = test.node.create_publisher(String, '/tse/events', 50)
    try:
        test.wait_until(lambda: any(i.node_name == 'hmi' for i in
                                    test.node.get_subscriptions_info_by_topic('/tse/events')),
                        10.0, 'the HMI reading /tse/events')
        page = browser.new_page()
        login(page, ready_line.url, 'vi', users['vi'][0])
        page.evaluate("document.querySelector('[data-tab=alarms]').click()")
        pub.publish(String(data=json.dumps({'time_s': 40.0, 'kind': f'feeder_stall_{tag}',
                                            'detail': {}})))
        for i in range(3):
            pub.publish(String(data=json.dumps({'time_s': 41.0 + i, 'kind': f'stall_{tag}',
                                                'detail': {'wall_gap_ms': 30.0 + i},
                                                'category': 'timing'})))
        text = page.wait_for(
            "(() => { const t = [...document.querySelectorAll('#events li.timing')]"
            f".map((li) => li.textContent).filter((x) => x.includes('stall_{tag} '));"
            " return t.length && t[0].includes('\\u00d7 3') ? t : null; })()", 15.0,
            what='the counted timing line')
        assert text == [f'simulator timing: stall_{tag} \u00d7 3, last at 43 s '
                        '{"wall_gap_ms":32}']
        events = page.evaluate("[...document.querySelectorAll('#events li.event')]"
                               ".map((li) => li.textContent)")
        assert any(f'feeder_stall_{tag}' in e for e in events)
        assert not any(f'"stall_{tag}"' in e for e in events)
    finally:
        test.node.destroy_publisher(pub)

QC = 'quality_controller'
PLANNED = 'grade_change.planned'


def test_quality_faceplate_switch_reset_and_lab_point_at_sample_time(browser, quality_line,
                                                                     users):
    """An engineer flips grade_change.planned (read back from the node), presses the MI
    controller's reset (the node's answer shown); a lab result appears on the MI chart at its
    sample window's middle, not at its arrival, and again after a reload (from history)."""
    line = quality_line
    page = browser.new_page()
    login(page, line.url, 'eng', users['eng'][0])
    page.evaluate("document.querySelector('[data-tab=controller]').click()")
    page.wait_for(f"Array.from(document.getElementById('ctrl').options).some(o => o.value === "
                  f"'{QC}')", 15.0, 'quality controller in the list')
    page.evaluate(f"document.getElementById('ctrl').value = '{QC}'")
    page.wait_for("!document.getElementById('fp-quality').classList.contains('hidden') && "
                  "!document.getElementById('gc-planned-sw').disabled && "
                  "document.getElementById('gc-planned-sw').checked", 15.0,
                  'switch shown with the node\'s value (planned)')
    assert line.test.get_parameters('/tse/' + QC, [PLANNED])[0] is True
    try:
        res = act_and_wait(page, 'gc-planned-sw')
        assert res['ok'] and res['text'] == f'{PLANNED} = false', res
        assert line.test.get_parameters('/tse/' + QC, [PLANNED])[0] is False
        page.wait_for("document.getElementById('gc-planned').textContent === 'naive step' && "
                      "!document.getElementById('gc-planned-sw').checked", 10.0)
        res = act_and_wait(page, 'gc-planned-sw')
        assert res['ok'] and res['text'] == f'{PLANNED} = true', res
        assert line.test.get_parameters('/tse/' + QC, [PLANNED])[0] is True
        page.wait_for("document.getElementById('gc-planned').textContent === "
                      "'optimised plan'", 10.0)
    finally:
        line.test.set_parameters('/tse/' + QC, {PLANNED: True})

    # the MI controller's ~/reset: the node's own answer in the banner, by the button and on
    # the faceplate's answer line
    res = act_and_wait(page, 'qc-reset-btn')
    answer = 'error memory and following timer cleared'
    assert res['ok'] and res['text'] == f'{QC}/reset: {answer}', res
    assert page.evaluate("document.getElementById('qc-reset-answer').textContent") == \
        f'{QC}/reset: {answer}'
    page.wait_for(f"document.getElementById('ctrl-answer').textContent === "
                  f"'reset: accepted: {answer}'", 10.0)

    # a lab result sampled 50..40 s ago (the frames are in sim time: the HMI runs on it)
    page.evaluate("document.querySelector('[data-tab=trends]').click()")
    page.evaluate("document.getElementById('window').value = '300'; "
                  "document.getElementById('window').dispatchEvent(new Event('change'))")
    page.wait_for('window.__hmi.charts.mi && window.__hmi.lastMessage.frame.t > 60', 20.0)
    now = page.evaluate('window.__hmi.lastMessage.frame.t')
    # the window's middle off the frames' 0.1 s grid: on it, the inserted x could be a frame's
    # own x and the joined-series check below would see that frame's value
    start, end, mi = now - 50.03, now - 40.0, 2.468
    mid = 0.5 * (start + end)
    pub = line.test.node.create_publisher(Float64MultiArray, '/tse/quality/lab/result',
                                          LATCHED_QOS)
    msg = Float64MultiArray(data=[start, end, mi, 1234.0])
    msg.layout.dim.append(MultiArrayDimension(label=LAB_RESULT_LABEL, size=4, stride=4))
    pub.publish(msg)
    # the point in the MI chart's own data: x = the window's middle, y = the lab MI
    on_chart = (f"(() => {{ const u = window.__hmi.charts.mi; "
                f"const li = u.series.findIndex(s => s.label === 'lab (at sample time)'); "
                f"const i = u.data[0].findIndex((x, k) => u.data[li][k] === {mi}); "
                f"return i < 0 ? null : [u.data[0][i], u.valToPos(u.data[0][i], 'x'), "
                f"u.valToPos(u.data[0][u.data[0].length - 1], 'x'), u.bbox.width / "
                f"devicePixelRatio, li, u.scales.x.min, u.scales.x.max, "
                f"u.data[0][u.data[0].length - 1]]; }})()")
    try:
        got = page.wait_for(on_chart, 15.0, 'lab point on the MI chart')
        x_t, x_px, newest_px, width_px, li, x_min, x_max, newest_t = got
        assert x_t == pytest.approx(mid, abs=1e-6), (x_t, mid)
        # drawn inside the plot at least 45 s of the axis left of the newest frame (the
        # result's arrival), where the axis puts the sample's middle
        px_per_s = width_px / (x_max - x_min)
        assert 0.0 <= x_px <= width_px and newest_t - x_t >= 45.0, got
        assert newest_px - x_px >= 45.0 * px_per_s - 1.0, got
        assert x_px == pytest.approx((mid - x_min) * px_per_s, abs=1.0), got
        # the other series are joined across the inserted x (undefined), not broken (null)
        assert page.evaluate(f"(() => {{ const u = window.__hmi.charts.mi; const i = "
                             f"u.data[0].indexOf({x_t}); return u.data[1][i] === undefined "
                             f"&& u.data[{li}].filter(v => v === {mi}).length === 1; }})()")
        # a reload rebuilds the trend from /api/history: the point is there again
        page.reload()
        page.wait_for("!document.getElementById('app-view').classList.contains('hidden') && "
                      "window.__hmi.updates > 2", 10.0, 'session kept over reload')
        page.evaluate("document.querySelector('[data-tab=trends]').click()")
        got = page.wait_for(on_chart, 15.0, 'lab point on the MI chart after a reload')
        assert got[0] == pytest.approx(mid, abs=1e-6), got
    finally:
        line.test.node.destroy_publisher(pub)
