// The technician console: camera grid in rig order (settings that differ from the rig's are highlighted),
// trigger test, live wire and fault logs, daemon/pipeline health, shoots (images, previews, 3D result,
// re-run, cancel, its pipeline jobs, exports), calibration and the paired booth kiosks (a one-time pairing code, unpair). The page is served only to a logged-in session (ui/web/server.py);
// if the session ends (logout elsewhere, daemon restart) the next call brings the login back.
import { api, events } from './api.js';
import { markGrid, noteChecks } from './checks.js';
import { HairViewer } from './viewer.js';
import { downloadButtons } from './downloads.js';
import { nodeCell, renderNodes } from './nodes.js';
import { SketchTool } from './sketch.js';
import { drawRigMap } from './rigmap.js';

const $ = (id) => document.getElementById(id);
const esc = (s) => String(s ?? '').replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));
const num = (v, digits = 3) => (v === null || v === undefined || Number.isNaN(Number(v)) ? '–' : Number(v).toFixed(digits));
let viewer = null;
let openShot = null;
let lastFault = 0;
let wireTimer = null;
let calibTimer = null;
let rigTimer = null;
let codeTimer = null;
let sketch = null;

function fail(e) {
  if (e && e.sessionLost) { location.href = '/console'; return; }
  $('console-error').textContent = e ? e.message : '';
}

async function call(path, options) {
  try {
    const r = await api(path, options);
    $('console-error').textContent = '';
    return r;
  } catch (e) {
    fail(e);
    throw e;
  }
}

function current() {
  const b = document.querySelector('[data-tab][aria-selected="true"]');
  return b ? b.dataset.tab : 'cameras';
}

function tab(name) {
  for (const b of document.querySelectorAll('[data-tab]')) b.setAttribute('aria-selected', String(b.dataset.tab === name));
  for (const p of document.querySelectorAll('[data-panel]')) p.hidden = p.dataset.panel !== name;
  clearInterval(wireTimer);
  if (name === 'cameras') loadRig();
  if (name === 'shots') loadShots();
  if (name === 'trigger') { loadWire(); loadFaults(); wireTimer = setInterval(loadWire, 2000); }
  if (name === 'calibration') loadCalibration();
  if (name === 'booths') loadBooths();
}

async function loadHealth() {
  try {
    const h = await api('/api/health');
    $('rig-id').textContent = h.rig_id ? `— ${h.rig_id}` : '';
    const bad = !h.running || h.calibration_error || h.trigger_error;
    const what = h.busy || (h.calibration_error ? `no calibration: ${h.calibration_error}` : (h.trigger_error ? `trigger: ${h.trigger_error}` : 'idle'));
    $('daemon-health').innerHTML = `<span class="${bad ? 'bad' : 'ok'}" data-testid="daemon-state">daemon ${esc(what)} · `
      + `${esc(h.cameras?.usable ?? '?')} / ${esc(h.cameras?.configured ?? '?')} cameras usable</span>`;
    const p = h.pipeline || {};
    const c = p.counts || {};
    $('pipeline-health').innerHTML = `<span class="${c.failed || p.worker === false ? 'bad' : 'ok'}">pipeline `
      + `${p.worker === false ? 'worker stopped' : 'worker up'}: ${esc(c.running || 0)} running, ${esc(c.queued || 0)} queued, `
      + `${esc(c.done || 0)} done, ${esc(c.failed || 0)} failed, ${esc(c.cancelled || 0)} cancelled</span>`;
  } catch (e) {
    $('daemon-health').innerHTML = `<span class="bad">${esc(e.message)}</span>`;
  }
}

const CONNECTION = { ready: 'ready', battery: 'low battery', 'card-full': 'card full', disconnected: 'disconnected',
  missing: 'missing', timeout: 'did not open', busy: 'busy', error: 'error', closed: 'closed',
  offline: 'offline (unplugged)', opening: 'opening' };

function settingsText(s) {
  if (!s) return 'settings unknown';
  const booth = [['WB', s.white_balance], ['style', s.picture_style], ['focus', s.focus_mode], ['drive', s.drive_mode],
    ['quality', s.image_quality], ['mirror lock-up', s.mirror_lockup == null ? null : (s.mirror_lockup ? 'on' : 'off')]]
    .filter(([, v]) => v != null).map(([k, v]) => ` · ${k} ${esc(v)}`).join('');
  return `ISO ${esc(s.iso)} · f/${esc(s.aperture)} · ${esc(s.shutter)} · ${esc(s.image_format)} → ${esc(s.capture_target)}${booth}`;
}

async function loadRig() {
  let rig;
  try { rig = await call('/web/rig'); } catch (e) { return; }
  const cams = rig.cameras || [];
  const attention = cams.filter((c) => !c.ok || c.differs);
  const t = rig.trigger || {};
  $('rig-summary').textContent = `${cams.length} cameras, ${attention.length} need attention · ${t.device || 'trigger'}: ${t.state || '?'}`
    + (t.cause ? ` — ${t.cause}` : '');
  const grid = $('camera-grid');
  grid.innerHTML = '';
  for (const c of cams) {
    const div = document.createElement('div');
    const diffs = c.settings_differences || {};
    div.className = 'cam';
    div.dataset.testid = `camera-${c.position}`;
    div.dataset.serial = c.serial;
    div.dataset.state = c.ok ? 'ready' : (c.connection === 'missing' ? 'missing' : 'error');
    div.dataset.connection = c.connection;
    if (c.differs) div.dataset.settings = 'differ';
    const thumb = c.last_frame ? `<img src="${esc(c.last_frame)}" alt="last frame of camera ${esc(c.position)}">` : '<div class="no-frame">no frame yet</div>';
    const rebind = (c.reconnections || []).slice(-1)[0];
    const diffText = Object.entries(diffs).map(([k, v]) => `${esc(k)} ${esc(v[1])} (rig ${esc(v[0])})`).join(', ');
    div.innerHTML = `${thumb}<div><span class="pos">${esc(c.position)}</span> ${esc(c.serial)} · ${esc(c.bus || '')}${nodeCell(c)}`
      + `${c.trigger_channel != null ? ` · ch ${esc(c.trigger_channel)}` : ''}</div>
      <div data-testid="camera-connection">${c.ok ? esc(CONNECTION[c.connection] || c.connection)
    : `<span class="why">${esc(CONNECTION[c.connection] || c.connection)}</span>`}
        · battery ${c.battery_pct ?? '?'} % · ${c.free_shots ?? '?'} shots</div>
      <div>${settingsText(c.settings)}</div>
      ${diffText ? `<div class="diff" data-testid="camera-diff">differs: ${diffText}</div>` : ''}
      ${c.cause ? `<div class="why" data-testid="camera-error">${esc(c.cause)}</div>` : ''}
      ${c.last_error && c.last_error !== c.cause ? `<div class="note">last error: ${esc(c.last_error)}</div>` : ''}
      ${rebind ? `<div class="note" data-testid="camera-rebound">re-bound on ${esc(rebind.port)} at ${esc(rebind.at)}`
        + ` (${esc(c.reconnections.length)}×)</div>` : ''}`;
    grid.appendChild(div);
  }
  renderNodes(rig, $('node-list'));
  markGrid(grid);
  grid.dataset.loaded = String(Date.now());
  loadRigMap(cams);
}

// the rig map (src/rigmap.js): the calibration's camera places, coloured by the states just read
async function loadRigMap(cams) {
  let map;
  try { map = await api('/web/rig-map'); } catch (e) { map = { cameras: [], error: e.message }; }
  drawRigMap($('rig-map'), map, cams, (cam, pos) => {
    const card = document.querySelector(`[data-testid="camera-${pos}"]`);
    for (const el of document.querySelectorAll('.cam.picked')) el.classList.remove('picked');
    if (card) { card.classList.add('picked'); card.scrollIntoView({ block: 'nearest' }); }
  });
}

async function fire(body) {
  $('trigger-result').textContent = 'firing…';
  try {
    const r = await call('/api/trigger-test', { method: 'POST', body });
    $('trigger-result').textContent = `fired ${r.channels?.length ?? '?'} channel(s); line spread ${num(r.spread_ms)} ms`
      + (r.feedback_spread_ms != null ? `; measured at the cameras (feedback) ${num(r.feedback_spread_ms)} ms` : '; no feedback line')
      + (r.missing_feedback && r.missing_feedback.length ? `; no feedback from channel(s) ${r.missing_feedback.join(', ')}` : '');
  } catch (e) {
    $('trigger-result').textContent = `trigger test failed: ${e.message}`;
  }
  loadWire();
}

async function loadWire() {
  let r;
  try { r = await api('/web/wire-log'); } catch (e) { fail(e); return; }
  const sel = $('wire-device');
  const chosen = sel.value;
  const devices = r.devices || [];
  const names = devices.map((d) => d.device);
  if (sel.options.length !== names.length || [...sel.options].some((o, i) => o.value !== names[i])) {
    sel.innerHTML = names.map((n) => `<option value="${esc(n)}">${esc(n)}</option>`).join('');
    if (names.includes(chosen)) sel.value = chosen;
  }
  const dev = devices.find((d) => d.device === sel.value) || devices[0];
  const log = $('wire-log');
  const atEnd = log.scrollTop + log.clientHeight >= log.scrollHeight - 4;
  log.textContent = dev && dev.lines.length ? dev.lines.join('\n') : (dev ? '(nothing on the wire yet)' : '(this trigger backend keeps no wire log)');
  if (atEnd) log.scrollTop = log.scrollHeight;
}

async function loadFaults() {
  let r;
  try { r = await api(`/web/faults?after=${lastFault}`); } catch (e) { fail(e); return; }
  const el = $('fault-log');
  const evs = r.events || [];
  if (evs.length && el.dataset.empty === 'true') el.textContent = '';
  for (const ev of evs) {
    el.textContent += `${new Date(ev.time * 1000).toLocaleTimeString()}  ${ev.text}\n`;
  }
  lastFault = Math.max(lastFault, r.last_event_id || 0);
  // an empty log says so, rather than being an empty black box
  if (!el.textContent) { el.textContent = 'no faults'; el.dataset.empty = 'true'; } else if (evs.length) el.dataset.empty = 'false';
  el.scrollTop = el.scrollHeight;
}

function seconds(v) {
  return v === null || v === undefined ? '' : `${Number(v).toFixed(1)} s`;
}

async function loadShots() {
  let r;
  try { r = await call('/web/shots?limit=50'); } catch (e) { return; }
  const rows = $('shot-rows');
  rows.innerHTML = '';
  for (const s of r.shots || []) {
    const tr = document.createElement('tr');
    tr.className = 'clickable';
    tr.dataset.testid = `shot-${s.id}`;
    tr.dataset.kind = s.kind || 'hair';
    if (s.pipeline) tr.dataset.pipeline = s.pipeline.state;
    if (s.decision) tr.dataset.decision = s.decision;
    if (s.damaged) tr.dataset.damaged = 'true';
    // a damaged shoot (its manifest is unusable) says so, and why, in its status cell
    const status = s.damaged
      ? `<span class="damaged" data-testid="shot-damaged" title="${esc(s.damaged)}">damaged</span> <span class="note">${esc(s.damaged)}</span>`
      : esc(s.status || s.state || s.where);
    const missing = (s.missing || []).map((m) => esc(m.position)).join(', ');
    const p = s.pipeline ? `${esc(s.pipeline.state)} ${seconds(s.pipeline_seconds)}`
      : (s.kind === 'calibration' ? '<span class="note">not for the hair pipeline</span>' : '');
    tr.innerHTML = `<td>${esc(s.id)}</td><td data-testid="shot-kind">${esc(s.kind || 'hair')}</td>`
      + `<td data-testid="shot-status">${status}</td><td>${esc(s.cameras_ok)} / ${esc(s.cameras_expected)}</td>`
      + `<td>${missing}</td><td>${esc(s.trigger_time || '')}</td><td>${seconds(s.timings_s && s.timings_s.total_s)}</td>`
      + `<td data-testid="shot-pipeline" class="job-${esc(s.pipeline ? s.pipeline.state : 'none')}">${p}</td>`
      + `<td data-testid="shot-decision">${esc(s.decision || '')}</td>`;
    tr.addEventListener('click', () => openShotDetail(s.id));
    rows.appendChild(tr);
  }
}

async function openShotDetail(id) {
  openShot = id;
  let d;
  try { d = await call(`/web/shots/${encodeURIComponent(id)}/summary`); } catch (e) { return; }
  $('shot-detail').hidden = false;
  $('shot-title').textContent = `Shoot ${id}`;
  const t = d.timings_s || {};
  $('shot-summary').textContent = `${d.kind === 'calibration' ? 'calibration shoot · ' : ''}`
    + (d.damaged ? `damaged: ${d.damaged} · ` : '')
    + `${d.status} (${d.where}) · ${d.cameras_ok} / ${d.cameras_expected} cameras`
    + (d.missing.length ? ` · missing: ${d.missing_detail.map((m) => `${m.position} (${m.error})`).join(', ')}` : '')
    + (t.total_s != null ? ` · capture ${seconds(t.total_s)}` : '')
    + (d.pipeline ? ` · pipeline ${d.pipeline}${d.pipeline_job && d.pipeline_job.cancelling ? ' (cancelling)' : ''}`
      + `${d.pipeline_error ? `: ${d.pipeline_error}` : ''}`
      : (d.kind === 'calibration' ? ' · not for the hair pipeline' : ' · pipeline not queued'))
    + (d.decision ? ` · booth: ${d.decision.keep ? 'kept' : 'retake'}` : '');
  $('rerun').disabled = d.kind === 'calibration' || d.where !== 'stored' || Boolean(d.damaged);
  $('cancel-pipeline').hidden = !d.pipeline_cancellable;
  $('cancel-pipeline').disabled = Boolean(d.pipeline_job && d.pipeline_job.cancelling);
  $('shot-jobs').innerHTML = (d.pipeline_jobs || []).map((j) => `<tr data-testid="job-${esc(j.id)}" data-state="${esc(j.state)}">`
    + `<td>${esc(j.id)}</td><td>${esc(j.stage || 'all stages')}</td>`
    + `<td class="job-${esc(j.state)}">${esc(j.state)}${j.cancelling ? ' (cancelling)' : ''}</td>`
    + `<td>${seconds(j.seconds)}</td><td>${esc(j.attempts)}</td><td>${esc(j.error || '')}</td></tr>`).join('')
    || '<tr><td colspan="6" class="note">no pipeline job</td></tr>';
  const chosen = $('rerun-stage').value;
  $('rerun-stage').innerHTML = '<option value="">all stages</option>' + (d.stages || []).map((s) => `<option value="${esc(s)}">${esc(s)}</option>`).join('');
  if ((d.stages || []).includes(chosen)) $('rerun-stage').value = chosen;
  $('downloads').innerHTML = downloadButtons(d.exports)
    + (d.cloud ? ` <a class="button small" data-testid="download-cloud" href="${esc(d.cloud)}" download>cloud (ply)</a>` : '')
    + (d.report ? ` <a class="button small" href="${esc(d.report)}" target="_blank">report</a>` : '')
    || '<span class="note">no exports yet</span>';
  for (const [el, url] of [[$('cloud-preview'), d.cloud_preview], [$('fit-preview'), d.fit_preview]]) {
    el.closest('figure').hidden = !url;
    if (url) el.src = url;
  }
  $('shot-images').innerHTML = (d.images || []).map((im) => (im.url
    ? `<a href="${esc(im.url)}" target="_blank" title="camera ${esc(im.position)} (${esc(im.serial)})"><img loading="lazy" src="${esc(im.thumb)}" alt="camera ${esc(im.position)}"><span>${esc(im.position)}</span></a>`
    : `<div class="missing" title="${esc(im.error)}">${esc(im.position)}<br>${esc(im.error || im.status)}</div>`)).join('');
  const view = $('shot-viewer');
  view.hidden = !d.hair;
  if (d.hair) {
    if (!viewer) viewer = new HairViewer(view);
    viewer.resize();
    viewer.load(d.preview || d.hair).catch((e) => { $('shot-summary').textContent += ` · cannot draw the hairstyle (${e.message})`; });
  }
  openSketch(id, d);
}

// the sketch tool (src/sketch.js) on a stored hair shoot with a result; opened once per shoot (a refresh of the
// shoot's details keeps the strokes being drawn)
function openSketch(id, d) {
  const area = $('shot-sketch');
  if (!d.hair || d.kind === 'calibration' || d.where !== 'stored' || d.damaged) { area.hidden = true; return; }
  if (!sketch) {
    sketch = new SketchTool(area, call);
    sketch.onAccepted = (shot) => { if (openShot === shot && viewer) viewer.load(`${d.hair}?t=${Date.now()}`).catch(() => {}); };
  }
  if (sketch.shot !== id || area.hidden) sketch.open(id);
}

async function rerun() {
  if (!openShot) return;
  const stage = $('rerun-stage').value;
  try {
    const job = await call(`/api/shots/${encodeURIComponent(openShot)}/pipeline`, { method: 'POST', body: stage ? { stage } : {} });
    $('rerun-result').textContent = `job ${job.id} queued${stage ? ` (from ${stage})` : ''}`;
  } catch (e) {
    $('rerun-result').textContent = `re-run refused: ${e.message}`;
  }
}

async function cancelPipeline() {
  if (!openShot) return;
  const id = openShot;
  try {
    const job = await call(`/api/shots/${encodeURIComponent(id)}/pipeline/cancel`, { method: 'POST', body: {} });
    $('rerun-result').textContent = job.state === 'cancelled' ? `job ${job.id} cancelled`
      : `job ${job.id} is stopping at its next progress report`;
  } catch (e) {
    $('rerun-result').textContent = `cancel refused: ${e.message}`;
  }
  if (openShot === id) openShotDetail(id);
}

async function loadCalibration() {
  let r;
  try { r = await call('/web/calibration'); } catch (e) { return; }
  const job = r.job;
  $('calibration-status').textContent = (job && r.running ? `${job.message} — ${job.stage || ''} ${job.fraction != null ? Math.round(100 * job.fraction) + ' %' : ''}` : r.message) || '';
  $('calibrate').disabled = r.running;
  $('calibration-rows').innerHTML = (r.cameras || []).map((c) => `<tr data-testid="calibration-${esc(c.position)}"><td>${esc(c.position)} ${esc(c.serial)}</td>`
    + `<td>${esc(c.image)}</td><td>${c.registered ? 'yes' : '<b class="why">no</b>'}</td><td>${num(c.mean_error_px)}</td><td>${esc(c.observations ?? '')}</td></tr>`).join('');
  clearTimeout(calibTimer);
  if (r.running) calibTimer = setTimeout(loadCalibration, 1000);
}

async function calibrate() {
  $('calibration-status').textContent = 'starting the calibration shoot…';
  try {
    await call('/web/calibration', { method: 'POST', body: {} });
  } catch (e) {
    $('calibration-status').textContent = `calibration refused: ${e.message}`;
    return;
  }
  loadCalibration();
}

const when = (t) => (t ? new Date(t * 1000).toLocaleString() : '');

async function loadBooths() {
  let r;
  try { r = await call('/web/pairing'); } catch (e) { return; }
  $('booth-rows').innerHTML = (r.booths || []).map((b) => `<tr data-testid="booth-${esc(b.id)}"><td>${esc(b.id)}</td>`
    + `<td>${esc(when(b.paired_at))}</td><td>${esc(b.how)}</td><td>${esc(b.address)}</td><td>${esc(when(b.last_seen))}</td>`
    + `<td>${esc(when(b.expires_at))}</td><td><button class="button small" data-unpair="${esc(b.id)}" `
    + `data-testid="unpair-${esc(b.id)}">Unpair</button></td></tr>`).join('')
    || '<tr><td colspan="7" class="note">no booth is paired: the kiosk shows "not paired"</td></tr>';
  for (const btn of document.querySelectorAll('[data-unpair]')) {
    btn.addEventListener('click', async () => {
      try { await call(`/web/pairing/${encodeURIComponent(btn.dataset.unpair)}/unpair`, { method: 'POST', body: {} }); } catch (e) { return; }
      loadBooths();
    });
  }
}

async function pairBooth() {
  let c;
  try { c = await call('/web/pairing/code', { method: 'POST', body: {} }); } catch (e) { return; }
  $('pairing-code').textContent = c.code;
  clearInterval(codeTimer);
  const end = Date.now() + 1000 * c.expires_in_s;
  const tick = () => {
    const left = Math.round((end - Date.now()) / 1000);
    if (left <= 0) {
      clearInterval(codeTimer);
      $('pairing-code').textContent = '';
      $('pairing-expiry').textContent = 'the code has expired: press Pair a booth for a new one';
      return;
    }
    $('pairing-expiry').textContent = `type it on the kiosk within ${Math.floor(left / 60)}:${String(left % 60).padStart(2, '0')} (it works once)`;
  };
  tick();
  codeTimer = setInterval(() => { tick(); if (Math.round((end - Date.now()) / 1000) % 5 === 0) loadBooths(); }, 1000);
}

for (const b of document.querySelectorAll('[data-tab]')) b.addEventListener('click', () => tab(b.dataset.tab));
$('fire-one').addEventListener('click', () => fire({ channel: Number($('trigger-channel').value) }));
$('fire-all').addEventListener('click', () => fire({ all: true }));
$('wire-device').addEventListener('change', loadWire);
$('rerun').addEventListener('click', rerun);
$('cancel-pipeline').addEventListener('click', cancelPipeline);
$('calibrate').addEventListener('click', calibrate);
$('pair-booth').addEventListener('click', pairBooth);
$('refresh-rig').addEventListener('click', loadRig);
$('apply-settings').addEventListener('click', async () => {
  $('rig-summary').textContent = 'applying the rig\'s settings to every camera…';
  try {
    const r = await call('/api/rig/apply-settings', { method: 'POST', body: {} });
    const cannot = Object.entries(r.unsupported || {}).map(([s, f]) => `${s}: ${Object.entries(f).map(([k, v]) => `${k} (${v})`).join(', ')}`);
    const failed = Object.entries(r.errors || {}).map(([s, e]) => `${s}: ${e}`);
    $('rig-summary').textContent = `${r.applied.length} camera(s) match the rig's settings`
      + (cannot.length ? `; cannot take: ${cannot.join('; ')}` : '') + (failed.length ? `; failed: ${failed.join('; ')}` : '');
  } catch (e) { /* shown */ }
  loadRig();
});
$('abort').addEventListener('click', async () => {
  try { const r = await call('/api/abort', { method: 'POST', body: {} }); $('rig-summary').textContent = r.aborting ? 'aborting the running shot…' : 'no shot is running'; } catch (e) { /* shown */ }
});
$('logout').addEventListener('click', async () => {
  try { await api('/console/logout', { method: 'POST' }); } catch (e) { /* logged out either way */ }
  location.href = '/console';
});

function soon(fn, ms = 300) {
  let t = null;
  return () => { clearTimeout(t); t = setTimeout(fn, ms); };
}
const rigSoon = soon(() => { if (current() === 'cameras') loadRig(); }, 500);
const faultsSoon = soon(loadFaults);
const shotsSoon = soon(() => {
  if (current() === 'shots') { loadShots(); if (openShot) openShotDetail(openShot); }
}, 800);
events({
  fault: () => { faultsSoon(); rigSoon(); },
  camera: faultsSoon,
  rig: () => { faultsSoon(); rigSoon(); },
  stored: () => { faultsSoon(); rigSoon(); loadHealth(); shotsSoon(); },
  pipeline: (d) => { loadHealth(); if (d.state === 'failed') faultsSoon(); if (d.state !== 'running' || d.cancelling) shotsSoon(); },
  state: loadHealth,
  checks: (d) => { noteChecks(d, $('camera-grid')); shotsSoon(); },
  dropped: () => { loadHealth(); loadFaults(); rigSoon(); },
}, { onOpen: loadHealth });
loadHealth();
loadRig();
loadFaults();
setInterval(loadHealth, 10000);
rigTimer = setInterval(() => { if (current() === 'cameras') loadRig(); }, 30000);
window.addEventListener('beforeunload', () => { clearInterval(rigTimer); clearInterval(wireTimer); });
