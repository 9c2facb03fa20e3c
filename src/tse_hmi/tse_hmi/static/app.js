// tse operator station page: no framework, uPlot (vendored) for trends, everything from the node.
'use strict';
(function () {
  const $ = (id) => document.getElementById(id);
  const S = { csrf: null, role: null, user: null, line: null, ws: null, last: null,
    paused: false, span: 300, rate: 10, tab: 'overview', charts: [], data: null,
    rowsBuilt: false, weightLabels: '', lab: [] };
  // lab: lab results at their sample time ({t, mi, viscosity, sample_start_s, sample_end_s},
  // t on the frames' time axis, placed by the node: tse_hmi/lab_points.py); for tests too
  window.__hmi = { updates: 0, seen: [], lastMessage: null, actions: [], lab: S.lab, charts: {} };

  const fmt = (v, d = 2) => (v === null || v === undefined || !isFinite(v)) ? '—' : Number(v).toFixed(d);
  const esc = (s) => String(s).replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));
  function clock(s) { s = ((s % 86400) + 86400) % 86400; const h = Math.floor(s / 3600), m = Math.floor(s / 60) % 60, x = Math.floor(s % 60);
    return [h, m, x].map((n) => String(n).padStart(2, '0')).join(':'); }

  function show(ok, text) {
    const el = $('action-msg'); el.textContent = text; el.className = 'msg banner ' + (ok ? 'ok' : 'err');
    window.__hmi.actions.push({ ok: ok, text: text });
  }

  async function api(path, opts) {
    const r = await fetch(path, Object.assign({ credentials: 'same-origin' }, opts || {}));
    let body = null; try { body = await r.json(); } catch (e) { body = null; }
    return { status: r.status, body: body };
  }

  async function act(payload) {
    if (!S.csrf) { show(false, 'not logged in'); return null; }
    const r = await api('/api/action', { method: 'POST', headers: { 'Content-Type': 'application/json', 'X-CSRF-Token': S.csrf },
      body: JSON.stringify(payload) });
    const msg = (r.body && r.body.message) || ('HTTP ' + r.status);
    show(r.status === 200 && r.body && r.body.ok, (r.status === 200 ? '' : (r.status === 403 ? 'refused: ' : 'rejected: ')) + msg);
    return r;
  }
  window.__hmiAct = act;

  // ---- login ----
  async function boot() {
    const r = await api('/api/session');
    if (r.status === 200 && r.body && r.body.ok) { start(r.body); } else { $('login-view').classList.remove('hidden'); }
  }
  $('login-form').addEventListener('submit', async (ev) => {
    ev.preventDefault();
    const r = await api('/api/login', { method: 'POST', headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify({ user: $('user').value, password: $('password').value }) });
    if (r.status === 200 && r.body.ok) { $('password').value = ''; start(r.body); }
    else { $('login-msg').textContent = (r.body && r.body.message) || ('HTTP ' + r.status); $('login-msg').className = 'msg err'; }
  });
  $('logout-btn').addEventListener('click', async () => {
    await api('/api/logout', { method: 'POST', headers: { 'X-CSRF-Token': S.csrf || '' } });
    location.reload();
  });

  function start(sess) {
    S.csrf = sess.csrf; S.role = sess.role; S.user = sess.user;
    $('login-view').classList.add('hidden'); $('app-view').classList.remove('hidden');
    $('who').textContent = sess.user + ' (' + sess.role + ')';
    document.querySelectorAll('button.write').forEach((b) => { b.disabled = sess.role === 'viewer'; });
    if (sess.role === 'viewer') { document.querySelectorAll('#tab-controller input').forEach((i) => { i.disabled = true; }); }
    connect();
  }

  // ---- push ----
  function connect() {
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    const ws = new WebSocket(proto + '//' + location.host + '/ws' + (S.line ? '?line=' + encodeURIComponent(S.line) : ''));
    S.ws = ws;
    ws.onopen = () => { $('conn').textContent = 'live'; $('conn').className = 'conn ok'; };
    ws.onclose = () => { $('conn').textContent = 'disconnected'; $('conn').className = 'conn bad'; setTimeout(() => boot2(), 1000); };
    ws.onmessage = (ev) => { const m = JSON.parse(ev.data); onUpdate(m); };
  }
  async function boot2() { const r = await api('/api/session'); if (r.status === 200) connect(); else location.reload(); }

  function onUpdate(m) {
    const first = S.line === null;
    if (S.line !== null && m.line !== S.line) return; // old line's message still in flight
    S.line = m.line; S.last = m; window.__hmi.updates += 1; window.__hmi.lastMessage = m;
    const sel = $('line');
    if (sel.options.length !== m.lines.length) {
      sel.innerHTML = m.lines.map((l) => '<option>' + esc(l) + '</option>').join('');
    }
    sel.value = m.line;
    renderOverview(m); renderController(m); renderAlarms(m); renderRecording(m);
    mergeLab(m.lab_points || []);
    trendUpdate(m, first);
  }
  $('line').addEventListener('change', () => {
    S.line = $('line').value; S.data = null; S.rowsBuilt = false; S.lab.length = 0;
    if (S.ws) S.ws.send(JSON.stringify({ line: S.line }));
    loadHistory();
  });

  // ---- overview ----
  function renderOverview(m) {
    const tb = document.querySelector('#signals tbody');
    if (!S.rowsBuilt) {
      tb.innerHTML = m.signals.map((s) => '<tr data-topic="' + esc(s.topic) + '"><td>' + esc(s.label) + '</td><td>' + esc(s.topic) +
        '</td><td class="num v"></td><td>' + esc(s.unit) + '</td><td class="num a"></td><td class="q"></td></tr>').join('');
      S.rowsBuilt = true;
    }
    const rows = tb.rows;
    m.signals.forEach((s, i) => {
      const r = rows[i]; if (!r) return;
      r.cells[2].textContent = s.quality === 'nan' ? 'NaN' : fmt(s.value, s.unit === 'kg/h' ? 3 : 2);
      r.cells[4].textContent = s.age === null ? '—' : s.age.toFixed(1) + ' s';
      r.cells[5].textContent = s.quality; r.cells[5].className = 'q q-' + s.quality;
      if (s.topic === 'die/melt_temperature' && s.value !== null) {
        const seen = window.__hmi.seen; seen.push([s.value, Date.now()]); if (seen.length > 3000) seen.splice(0, 1000);
      }
    });
    const by = {}; m.signals.forEach((s) => { by[s.topic] = s; });
    $('big-tm').textContent = fmt(by['die/melt_temperature'].value);
    $('big-pm').textContent = fmt(by['die/melt_pressure'].value, 1);
    $('big-n').textContent = fmt(by['drive/screw_speed'].value, 1);
    $('big-f').textContent = fmt(by['feeder/feed_rate'].value, 3);
    $('big-mi').textContent = fmt((by['quality/melt_index'] || {}).value, 3);
    // field connections: the PLC / feeder bridges' diagnostics (or the simulator's)
    const conn = m.diagnostics.filter((d) => /(plc_bridge|feeder_bridge|extruder_sim|virtual_devices)$/.test(d.name.split(':')[0]));
    $('connections').innerHTML = conn.length ? 'Connections: ' + conn.map((d) => '<span class="lv-' + d.level + '">' +
      esc(d.name.split('/').pop().replace(': ', ' · ')) + ' ' + d.level + (d.values.state ? ' (' + esc(d.values.state) + ')' : '') + ': ' +
      esc(d.message) + '</span>').join(' · ') : 'Connections: no simulator or bridge reports on this line';
    const c = activeCtrl(m); $('big-mode').textContent = c ? (c.name + ' ' + (c.mode || '?').toUpperCase()) : 'no controller';
  }

  // ---- controller faceplate ----
  function activeCtrl(m) {
    const sel = $('ctrl');
    const names = m.controllers.map((c) => c.name);
    if (sel.dataset.names !== names.join(',')) {
      sel.innerHTML = names.map((n) => '<option>' + esc(n) + '</option>').join('');
      sel.dataset.names = names.join(',');
      if (m.active_controller) sel.value = m.active_controller;
    }
    return m.controllers.find((c) => c.name === sel.value) || null;
  }
  function renderController(m) {
    const c = activeCtrl(m);
    const p = c ? c.params : {};
    $('mode').textContent = c ? (c.mode || 'unknown').toUpperCase() : 'no controller on this line';
    $('ctrl-status').textContent = c ? (c.status || '—') : '—';
    $('ctrl-answer').textContent = c ? (c.last_answer || '—') : '—';
    const quality = !!c && c.kind === 'quality';
    $('fp-melt').classList.toggle('hidden', quality); $('fp-quality').classList.toggle('hidden', !quality);
    $('sp-tm-cur').textContent = fmt(p['setpoint.melt_temperature']);
    $('sp-pm-cur').textContent = fmt(p['setpoint.melt_pressure'], 1);
    const by = {}; m.signals.forEach((s) => { by[s.topic] = s; });
    const val = (t) => (by[t] || {}).value;
    $('man-n-cur').textContent = fmt(val('drive/screw_speed/command'), 1);
    $('man-f-cur').textContent = fmt(val('feeder/feed_rate/command'), 3);
    $('sp-mi-cur').textContent = fmt(p['setpoint.melt_index'], 3);
    $('mi-cur').textContent = fmt(val('quality/melt_index'), 3);
    $('mi-ref').textContent = fmt(val('quality/melt_index/reference'), 3);
    $('man-b-cur').textContent = fmt(val('feeder/blend/command'), 3);
    $('blend-cur').textContent = fmt(val('feeder/blend'), 3);
    const gc = by['quality/grade_change/progress'];
    const running = gc && gc.quality === 'fresh';
    $('gc-progress').value = running ? gc.value : 0;
    $('gc-pct').textContent = running ? (100 * gc.value).toFixed(1) + ' %' : 'no grade change running';
    const planned = p['grade_change.planned'];
    $('gc-planned').textContent = planned === undefined ? '—' : (planned ? 'optimised plan' : 'naive step');
    // the switch shows the node's value (polled), except while a write of it is on its way
    const sw = $('gc-planned-sw');
    if (!S.planSending && planned !== undefined) sw.checked = !!planned;
    sw.disabled = S.role !== 'engineer' || planned === undefined || !!S.planSending;
    $('qc-reset-btn').disabled = S.role === 'viewer' || !quality;
    $('bias-reset-btn').disabled = S.role !== 'engineer';
    const rows = quality ? [['blend min', 'blend.min', 'fraction'], ['blend max', 'blend.max', 'fraction'], ['blend rate', 'blend.rate_per_s', '1/s'],
      ['on-spec band', 'grade_change.band_pct', '%']] : [['N min', 'screw_speed.min_rpm', 'rpm'], ['N max', 'screw_speed.max_rpm', 'rpm'], ['N rate', 'screw_speed.rate_rpm_s', 'rpm/s'],
      ['F min', 'feed_rate.min_kg_h', 'kg/h'], ['F max', 'feed_rate.max_kg_h', 'kg/h'], ['F rate', 'feed_rate.rate_kg_h_s', 'kg/h/s']];
    document.querySelector('#bounds tbody').innerHTML = rows.map((r) => '<tr><td>' + r[0] + '</td><td>' + esc(r[1]) + '</td><td class="num">' +
      fmt(p[r[1]], 3) + '</td><td>' + r[2] + '</td></tr>').join('');
    const manual = c && c.mode === 'manual' && S.role !== 'viewer';
    ['man-n-btn', 'man-f-btn', 'man-b-btn'].forEach((id) => { $(id).disabled = !manual; });
  }
  function ctrlName() { return $('ctrl').value; }
  $('btn-auto').addEventListener('click', () => act({ action: 'mode', line: S.line, controller: ctrlName(), auto: true }));
  $('btn-manual').addEventListener('click', () => act({ action: 'mode', line: S.line, controller: ctrlName(), auto: false }));
  function numberOf(id) { const t = $(id).value.trim(); if (t === '') return null; const v = Number(t); return v; }
  function sendNumber(id, payload) {
    const v = numberOf(id);
    if (v === null || !isFinite(v)) { show(false, 'rejected: enter a finite number'); return; }
    payload.value = v; act(payload);
  }
  $('sp-tm-btn').addEventListener('click', () => sendNumber('sp-tm', { action: 'setpoint', line: S.line, controller: ctrlName(), name: 'setpoint.melt_temperature' }));
  $('sp-pm-btn').addEventListener('click', () => sendNumber('sp-pm', { action: 'setpoint', line: S.line, controller: ctrlName(), name: 'setpoint.melt_pressure' }));
  $('man-n-btn').addEventListener('click', () => sendNumber('man-n', { action: 'manual', line: S.line, topic: 'drive/screw_speed/command' }));
  $('man-f-btn').addEventListener('click', () => sendNumber('man-f', { action: 'manual', line: S.line, topic: 'feeder/feed_rate/command' }));
  $('sp-mi-btn').addEventListener('click', () => sendNumber('sp-mi', { action: 'setpoint', line: S.line, controller: ctrlName(), name: 'setpoint.melt_index' }));
  $('man-b-btn').addEventListener('click', () => sendNumber('man-b', { action: 'manual', line: S.line, topic: 'feeder/blend/command' }));
  // grade_change.planned (engineer): a boolean parameter, set through the node's set_parameters
  $('gc-planned-sw').addEventListener('change', async () => {
    S.planSending = true;
    try { await act({ action: 'tune', line: S.line, controller: ctrlName(), name: 'grade_change.planned', value: $('gc-planned-sw').checked }); }
    finally { S.planSending = false; if (S.last) renderController(S.last); }
  });
  // the quality loop's resets: the node's own answer in the banner and next to the button
  async function reset(payload, out) {
    const r = await act(payload);
    $(out).textContent = (r && r.body && r.body.message) || (r ? 'HTTP ' + r.status : 'not sent');
  }
  $('qc-reset-btn').addEventListener('click', () => reset({ action: 'reset_controller', line: S.line, controller: ctrlName() }, 'qc-reset-answer'));
  $('bias-reset-btn').addEventListener('click', () => reset({ action: 'reset_bias', line: S.line }, 'bias-reset-answer'));

  // ---- alarms, diagnostics, events ----
  function renderAlarms(m) {
    const unack = m.alarms.filter((a) => a.state.startsWith('unack')).length;
    $('alarm-count').textContent = unack ? String(unack) : '';
    if (S.tab !== 'alarms') return;
    document.querySelector('#alarms tbody').innerHTML = m.alarms.map((a) => '<tr class="st-' + a.state + '"><td>' + a.state + '</td><td class="lv-' + a.severity + '">' +
      a.severity + '</td><td>' + esc(a.key) + '</td><td>' + esc(a.message) + '</td><td>' + new Date(a.since * 1000).toLocaleTimeString() +
      '</td><td>' + (a.state.startsWith('unack') ? '<button class="ack write" data-key="' + esc(a.key) + '">Ack</button>' : esc(a.acked_by)) + '</td></tr>').join('');
    document.querySelector('#diagnostics tbody').innerHTML = m.diagnostics.map((d) => '<tr><td class="lv-' + d.level + '">' + d.level + '</td><td>' + esc(d.name) +
      '</td><td>' + esc(d.message) + '</td><td class="num">' + d.age.toFixed(1) + ' s</td><td class="vals">' +
      esc(Object.entries(d.values).slice(0, 12).map((kv) => kv[0] + '=' + kv[1]).join(' · ')) + '</td></tr>').join('');
    const items = m.audit.map((r) => ['action', new Date(r.time * 1000).toLocaleTimeString() + ' ' + r.user + ' ' + r.action + ' ' + r.target + ' ' +
      JSON.stringify(r.old) + ' -> ' + JSON.stringify(r.new) + ' ' + (r.accepted ? 'accepted' : 'REJECTED: ' + r.reason)])
      .concat((m.timing_events || []).map((t) => ['timing', 'simulator timing: ' + t.kind + ' \u00d7 ' + t.count + ', last at ' + t.last_time_s + ' s ' +
        JSON.stringify(t.last_detail)]))
      .concat(m.events.filter((e) => e.source !== 'hmi').map((e) => ['event', new Date(e._received * 1000).toLocaleTimeString() + ' ' + JSON.stringify(e)]));
    $('events').innerHTML = items.map((i) => '<li class="' + i[0] + '">' + esc(i[1]) + '</li>').join('');
    document.querySelectorAll('button.ack').forEach((b) => { b.disabled = S.role === 'viewer'; });
  }
  $('alarms').addEventListener('click', (ev) => {
    const b = ev.target.closest('button.ack'); if (b) act({ action: 'ack', key: b.dataset.key });
  });
  $('ack-all-btn').addEventListener('click', () => act({ action: 'ack_all', line: S.line }));

  // ---- recording and identification ----
  function renderRecording(m) {
    const rec = m.diagnostics.find((d) => /\/recorder$/.test(d.name.split(':')[0]));
    $('rec-state').textContent = rec ? (rec.level + ' ' + rec.message) : 'no recorder node on this line';
    const e = m.excitation || {};
    if (e.progress !== undefined) {
      $('exc-progress').value = e.progress;
      $('exc-pct').textContent = (100 * e.progress).toFixed(1) + ' %' + (e.age > 5 ? ' (no update for ' + e.age.toFixed(0) + ' s)' : '');
    }
    if (e.metadata && S.tab === 'recording') $('exc-meta').textContent = JSON.stringify(e.metadata, null, 1);
  }
  $('rec-start').addEventListener('click', () => act({ action: 'record', line: S.line, start: true }));
  $('rec-stop').addEventListener('click', () => act({ action: 'record', line: S.line, start: false }));
  $('exc-abort').addEventListener('click', () => { if (confirm('Abort the excitation and ramp to nominal?')) act({ action: 'abort_excitation', line: S.line }); });

  // ---- tabs ----
  document.querySelectorAll('nav .tab').forEach((b) => b.addEventListener('click', () => {
    document.querySelectorAll('nav .tab').forEach((x) => x.classList.toggle('active', x === b));
    S.tab = b.dataset.tab;
    document.querySelectorAll('.tab-page').forEach((p) => p.classList.toggle('hidden', p.id !== 'tab-' + S.tab));
    if (S.tab === 'trends') { buildCharts(); redraw(); }
    if (S.last) { renderAlarms(S.last); renderRecording(S.last); }
  }));

  // ---- trends ----
  // the lab's MI is drawn at the middle of its sample window (S.lab), not at its arrival
  const LAB_COL = 'lab.sample';
  function mergeLab(points) {
    let added = false;
    points.forEach((p) => {
      if (S.lab.some((q) => q.sample_start_s === p.sample_start_s && q.sample_end_s === p.sample_end_s)) return;
      S.lab.push(p); added = true;
    });
    if (added) { S.lab.sort((a, b) => a.t - b.t); if (S.lab.length > 500) S.lab.splice(0, S.lab.length - 500); }
    return added;
  }
  // a chart's data; the lab chart gets one extra x per lab point in the window, where the
  // other series are undefined (uPlot joins lines across undefined, breaks them at null)
  function chartData(c) {
    const t = S.data.t, cols = c.def.cols.map((col) => S.data[col[0]] || t.map(() => null));
    if (!c.def.lab) return [t].concat(cols);
    const li = c.def.cols.findIndex((col) => col[0] === LAB_COL);
    const n = t.length;
    const pts = n ? S.lab.filter((p) => p.mi !== null && p.t >= t[0] && p.t <= t[n - 1]) : [];
    const x = [], ys = cols.map(() => []);
    let j = 0;
    const point = (p) => { x.push(p.t); ys.forEach((y, k) => y.push(k === li ? p.mi : undefined)); };
    for (let i = 0; i < n; i++) {
      while (j < pts.length && pts[j].t < t[i]) point(pts[j++]);
      x.push(t[i]); ys.forEach((y, k) => y.push(k === li ? null : cols[k][i]));
    }
    while (j < pts.length) point(pts[j++]);
    return [x].concat(ys);
  }
  const CHARTS = [
    { title: 'T_m die melt temperature [°C]', cols: [['die/melt_temperature', 'T_m', '#c0392b'], ['die/melt_temperature/filtered', 'T_m filtered', '#e59866'], ['sp.melt_temperature', 'set-point', '#17202a', [6, 4]]] },
    { title: 'P_m die melt pressure [psi]', cols: [['die/melt_pressure', 'P_m', '#2471a3'], ['die/melt_pressure/filtered', 'P_m filtered', '#85c1e9'], ['sp.melt_pressure', 'set-point', '#17202a', [6, 4]]] },
    { title: 'N screw speed [rpm]', cols: [['drive/screw_speed', 'N', '#1e8449'], ['drive/screw_speed/command', 'command', '#7d3c98'], ['screw_speed.min_rpm', 'min', '#999', [2, 3]], ['screw_speed.max_rpm', 'max', '#999', [2, 3]]] },
    { title: 'F feed rate [kg/h]', cols: [['feeder/feed_rate', 'F', '#b9770e'], ['feeder/feed_rate/command', 'command', '#7d3c98'], ['feed_rate.min_kg_h', 'min', '#999', [2, 3]], ['feed_rate.max_kg_h', 'max', '#999', [2, 3]]] },
    { title: 'melt index [g/10 min]: soft sensor ± 2σ, lab, true, set-point', lab: true, cols: [['quality/melt_index', 'MI soft', '#7d3c98'],
      ['mi.lower_2s', '−2σ', '#c39bd3', [2, 3]], ['mi.upper_2s', '+2σ', '#c39bd3', [2, 3]], [LAB_COL, 'lab (at sample time)', '#c0392b', null, true],
      ['quality/true_melt_index', 'true (sim)', '#1e8449'], ['quality/melt_index/setpoint', 'set-point', '#17202a', [6, 4]],
      ['quality/melt_index/reference', 'reference', '#5d6d7e', [2, 2]]] },
    { title: 'blend [HDPE1 mass fraction]', cols: [['feeder/blend', 'blend', '#b9770e'], ['feeder/blend/command', 'command', '#7d3c98'],
      ['blend.min', 'min', '#999', [2, 3]], ['blend.max', 'max', '#999', [2, 3]]] },
    { title: 'drive torque [N·m]', cols: [['drive/torque', 'torque', '#5d6d7e']] },
    { title: 'barrel zones [°C]', cols: [1, 2, 3, 4, 5].map((i) => ['barrel/zone' + i + '/temperature', 'zone ' + i, ['#c0392b', '#d35400', '#b7950b', '#1e8449', '#2471a3'][i - 1]]) },
    { title: 'regime weights h_i', weights: true, cols: [0, 1, 2, 3, 4, 5].map((i) => ['h.' + i, 'h' + (i + 1), ['#c0392b', '#1e8449', '#2471a3', '#b7950b', '#7d3c98', '#5d6d7e'][i]]) },
  ];
  function emptyData() { const d = { t: [] }; CHARTS.forEach((c) => c.cols.forEach((col) => { d[col[0]] = []; })); return d; }
  function buildCharts() {
    if (S.charts.length) return;
    const host = $('charts');
    const labels = (S.last && S.last.weights.labels) || [];
    CHARTS.forEach((c) => {
      const div = document.createElement('div'); div.className = 'chart';
      div.innerHTML = '<h4>' + esc(c.title) + '</h4>'; host.appendChild(div);
      if (c.weights) { div.dataset.weights = '1'; div.classList.toggle('hidden', !labels.length); }
      const series = [{ value: (u, v) => v === null ? '—' : clock(v) }].concat(c.cols.map((col, i) => Object.assign({
        label: c.weights && labels[i] ? labels[i] : col[1], stroke: col[2], dash: col[3] || undefined, width: 1.5, spanGaps: false,
        value: (u, v) => v === null || v === undefined ? '—' : v.toFixed(3) },
        // col[4]: points only (sparse samples such as lab results)
        col[4] ? { paths: () => null, points: { show: true, size: 7, fill: col[2] } } : {})));
      const entry = { def: c, div: div, zoomed: false };
      if (c.lab) { div.dataset.lab = '1'; }
      const u = new uPlot({ width: Math.max(400, div.clientWidth - 8), height: 220, series: series,
        // h_i in [0, 1], summing to 1 (eq. 7.3-7.4): a fixed axis shows their share at a glance
        scales: c.weights ? { x: { time: false }, y: { range: [0, 1] } } : { x: { time: false } },
        axes: [{ values: (u, splits) => splits.map(clock) }, { size: 60 }], cursor: { drag: { x: true, y: false } },
        hooks: { setSelect: [(u) => { if (u.select.width > 0) entry.zoomed = true; }] } },
      [[]].concat(c.cols.map(() => [])), div);
      div.addEventListener('dblclick', () => { entry.zoomed = false; redraw(); });
      entry.u = u; S.charts.push(entry);
      if (c.lab) window.__hmi.charts.mi = u;
    });
  }
  async function loadHistory() {
    if (!S.line) return;
    const period = 1 / S.rate;
    const r = await api('/api/history?line=' + encodeURIComponent(S.line) + '&span=' + S.span + '&period=' + period);
    if (r.status !== 200) return;
    const d = emptyData(); d.t = r.body.t;
    Object.keys(d).forEach((k) => { if (k !== 't') d[k] = r.body.series[k] || d.t.map(() => null); });
    S.data = d; mergeLab(r.body.lab_points || []); redraw();
  }
  function trendUpdate(m, first) {
    if (first || !S.data) { if (!S.loading) { S.loading = true; loadHistory().finally(() => { S.loading = false; }); } return; }
    const d = S.data, f = m.frame, n = d.t.length;
    if (n && f.t <= d.t[n - 1] + 1 / S.rate - 1e-6) return;  // acquisition rate
    d.t.push(f.t);
    Object.keys(d).forEach((k) => { if (k !== 't') d[k].push(f.values[k] === undefined ? null : f.values[k]); });
    let cut = 0; while (cut < d.t.length && d.t[cut] < f.t - S.span) cut++;
    if (cut) Object.keys(d).forEach((k) => d[k].splice(0, cut));
    const wl = (m.weights.labels || []).join(',');
    if (wl !== S.weightLabels) {
      S.weightLabels = wl;
      S.charts.forEach((c) => {
        if (!c.def.weights) return;
        c.div.classList.toggle('hidden', !wl);
        // the scheduler names its regimes (e.g. N=100 rpm): relabel the series and legend
        // and show as many series as it has regimes; a chart built hidden gets its width now
        const rows = c.u.root.querySelectorAll('.u-legend .u-series');
        const n = (m.weights.labels || []).length;
        c.def.cols.forEach((col, i) => {
          const label = m.weights.labels[i] || col[1];
          c.u.series[i + 1].label = label;
          const row = rows[i + 1];
          if (row) { row.querySelector('.u-label').textContent = label; row.style.display = i < n ? '' : 'none'; }
        });
        if (wl) c.u.setSize({ width: Math.max(400, c.div.clientWidth - 8), height: 220 });
      });
    }
    if (S.tab === 'trends' && !S.paused) redraw();
  }
  function redraw() {
    if (!S.data || !S.charts.length) return;
    S.charts.forEach((c) => {
      if (c.div.classList.contains('hidden')) return;
      c.u.setData(chartData(c), !c.zoomed);
    });
  }
  $('window').addEventListener('change', () => { S.span = Number($('window').value); S.charts.forEach((c) => { c.zoomed = false; }); loadHistory(); });
  $('rate').addEventListener('change', () => { S.rate = Number($('rate').value); loadHistory(); });
  $('pause-btn').addEventListener('click', () => { S.paused = !S.paused; $('pause-btn').textContent = S.paused ? 'Resume' : 'Pause'; if (!S.paused) redraw(); });
  $('csv-btn').addEventListener('click', () => {
    const a = document.createElement('a');
    // a zoomed chart shows less than the window: export what it shows
    const z = S.charts.find((c) => c.zoomed && !c.div.classList.contains('hidden') && c.u.scales.x.min !== null);
    a.href = '/api/trend.csv?line=' + encodeURIComponent(S.line) + '&span=' + S.span + '&period=' + (1 / S.rate) +
      (z ? '&from=' + z.u.scales.x.min + '&to=' + z.u.scales.x.max : '');
    window.__hmi.csvHref = a.href;
    a.download = ''; document.body.appendChild(a); a.click(); a.remove();
  });

  boot();
})();
