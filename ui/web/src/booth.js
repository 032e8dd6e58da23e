// The booth page: one button; then the shot's progress live from the event stream (cameras fired, photos
// arriving n / 66, verification, the pipeline's stages); then the 3D hairstyle and the reference photo with
// Keep / Retake. Failures speak plainly ("Camera 37 did not deliver — please stay seated, retaking") and every
// screen has a way forward: a failed capture is retaken once by itself, then the person chooses; a watchdog
// re-reads the shot from the daemon when the events go quiet, so a lost event never leaves the page stuck.
// A retake records the decision, which cancels the old shot's pipeline job on the daemon (the new photos do not
// wait behind it); a job cancelled from elsewhere (the console) is said plainly, with the button to start again.
// Too many photos in a minute (429) says how long to wait, counting down; a pipeline queue over its cap says that
// processing is behind and the photos are kept (on the idle screen too). The page is served only to a paired booth:
// if the pairing ends (unpaired from the console), the next call reloads it, and the server shows "not paired".
import { api, events } from './api.js';
import { qualityNote, retakeReason } from './checks.js';
import { HairViewer } from './viewer.js';
import { CAPTURE_SHARE, StageClock, countdown as countDown, plainMessage, stageWords, timeLeftWords, turnSlowly } from './boothguide.js';

const $ = (id) => document.getElementById(id);
const root = $('booth');
const CAPTURE_STALL_MS = 45000; // no event of the shot while its photos are taken
const PIPELINE_STALL_MS = 300000; // no progress while the hair is built
const AUTO_RETAKE_S = 6;
const MAX_AUTO_RETAKES = 1; // per button press: a second failure asks the person
const DONE_RETURN_MS = 45000;
const COUNTDOWN_S = 3; // 3-2-1 before the cameras fire (src/boothguide.js)

let st = null; // the shot being followed (see fresh())
let viewer = null;
let watchdog = null;
let countdown = null;
let doneTimer = null;
let autoRetakes = 0;
let pipelineStages = [];
let clock = null; // the pipeline's stage clock (bar and time left) of the shot being followed

function fresh() {
  return {
    shot: null, starting: false, buffer: [], phase: 'capture', stored: false, partial: false, awaitingChoice: false,
    resultReady: false, resultShown: false, decided: false, cancelled: false, cams: new Map(), failed: new Map(), stages: [],
    current: null,
  };
}
st = fresh();

function show(phase) {
  root.dataset.phase = phase;
  for (const s of document.querySelectorAll('.screen')) s.hidden = s.id !== phase;
}

function step(name, state) {
  const li = document.querySelector(`[data-step="${name}"]`);
  if (li) li.dataset.state = state; // "active" | "done" | "failed"
}

function bar(fraction) {
  $('bar-fill').style.width = `${Math.round(100 * Math.max(0, Math.min(1, fraction)))}%`;
}

function note(text) {
  $('progress-note').textContent = text;
}

function armWatchdog() {
  clearTimeout(watchdog);
  if (!st.shot || st.resultShown) return;
  watchdog = setTimeout(resync, st.phase === 'pipeline' ? PIPELINE_STALL_MS : CAPTURE_STALL_MS);
}

function stopTimers() {
  clearTimeout(watchdog);
  clearInterval(countdown);
  clearTimeout(doneTimer);
  countdown = null;
}

/** "Too many photos": how long to wait, counting down, and the button only once the wait is over. */
function waitProblem(seconds) {
  problem('', { retakeLabel: 'Try again' });
  root.dataset.problem = 'rate-limited';
  let left = Math.max(1, seconds);
  const button = $('retake-after-problem');
  const tick = () => {
    $('problem-text').textContent = left > 0
      ? `That was a lot of photos in a short time. Please wait ${left} s, then try again.`
      : 'You can take a photo again now.';
    button.disabled = left > 0;
    if (left-- <= 0) { clearInterval(countdown); countdown = null; }
  };
  tick();
  countdown = setInterval(tick, 1000);
}

function problem(text, { canContinue = false, autoRetakeS = 0, retakeLabel = 'Retake now' } = {}) {
  stopTimers();
  delete root.dataset.problem;
  $('retake-after-problem').disabled = false;
  $('problem-text').textContent = text;
  $('continue-anyway').hidden = !canContinue;
  $('retake-after-problem').textContent = retakeLabel;
  $('countdown').textContent = '';
  st.awaitingChoice = canContinue;
  show('problem');
  if (autoRetakeS > 0) {
    let left = autoRetakeS;
    const tick = () => {
      $('countdown').textContent = `Retaking in ${left} s…`;
      if (left-- <= 0) { clearInterval(countdown); countdown = null; retake(true); }
    };
    tick();
    countdown = setInterval(tick, 1000);
  }
}

function names(list) {
  return list.length === 1 ? list[0] : `${list.slice(0, -1).join(', ')} and ${list[list.length - 1]}`;
}

/** "Camera 37", "Cameras 12 and 37" or "5 cameras", from the cameras that failed in this shot. */
function whoFailed(missing) {
  const positions = new Set(st.failed.keys());
  for (const serial of Object.keys(missing || {})) {
    const pos = st.cams.get(serial);
    positions.add(pos !== undefined ? pos : serial);
  }
  const list = [...positions].sort((a, b) => Number(a) - Number(b));
  if (list.length === 0) return null;
  if (list.length > 3) return `${list.length} cameras`;
  return `${list.length === 1 ? 'Camera' : 'Cameras'} ${names(list.map(String))}`;
}

function stageLabel(name) {
  return stageWords(name);
}

function stageItem(name) {
  let li = document.querySelector(`#stages li[data-stage="${CSS.escape(name)}"]`);
  if (!li) {
    li = document.createElement('li');
    li.dataset.stage = name;
    li.dataset.testid = `stage-${name}`;
    li.innerHTML = '<span class="label"></span> <span class="pct"></span>';
    li.querySelector('.label').textContent = stageLabel(name);
    $('stages').appendChild(li);
    if (!st.stages.includes(name)) st.stages.push(name);
  }
  return li;
}

function stageProgress(name, fraction, message) {
  if (!name || name === 'pipeline') return;
  if (!st.stages.includes(name) && pipelineStages.length) {
    // the pipeline reports a stage it did not declare: its declared list is not this run's, drop the unseen ones
    for (const li of [...document.querySelectorAll('#stages li')]) {
      if (!li.dataset.state) { li.remove(); st.stages = st.stages.filter((s) => s !== li.dataset.stage); }
    }
    pipelineStages = [];
  }
  const li = stageItem(name);
  if (st.current && st.current !== name) {
    const prev = stageItem(st.current);
    prev.dataset.state = 'done';
    prev.querySelector('.pct').textContent = '';
  }
  st.current = name;
  li.dataset.state = 'active';
  if (typeof fraction === 'number') li.querySelector('.pct').textContent = `${Math.round(100 * fraction)} %`;
  $('stage').textContent = `— ${stageLabel(name)}`;
  const plain = plainMessage(message);
  if (plain) note(plain);
  if (!clock) clock = new StageClock(pipelineStages.length ? pipelineStages : st.stages);
  const at = clock.at(name, typeof fraction === 'number' ? fraction : 0);
  bar(CAPTURE_SHARE + (1 - CAPTURE_SHARE) * Math.min(1, at.fraction));
  $('time-left').textContent = timeLeftWords(at.leftS);
}

function resetProgress() {
  for (const li of document.querySelectorAll('[data-step]')) delete li.dataset.state;
  $('frame-count').textContent = '0 / 0';
  $('stage').textContent = '';
  $('stages').innerHTML = '';
  for (const name of pipelineStages) stageItem(name);
  $('progress-title').textContent = 'Taking your photo…';
  $('progress-back').hidden = true;
  $('time-left').textContent = '';
  clock = null;
  bar(0);
  note('Hold still…');
  delete root.dataset.result;
  delete root.dataset.pipeline;
}

async function decide(shotId, keep) {
  try {
    await api(`/web/shots/${encodeURIComponent(shotId)}/decision`, { method: 'POST', body: { keep } });
  } catch (e) {
    if (e.sessionLost) location.reload();
    // the shoot stays stored either way; the technician sees it undecided
  }
}

async function startShot() {
  if (st.starting) return;
  stopTimers();
  const previous = st;
  st = fresh();
  if (previous.shot && previous.stored && !previous.decided) decide(previous.shot, false); // abandoned: a retake
  resetProgress();
  $('shoot').disabled = true;
  st.starting = true;
  if (!autoRetakes) { // a retake the booth starts by itself has counted down on its problem screen already
    show('get-ready');
    await countDown($('countdown-number'), COUNTDOWN_S);
  }
  show('progress');
  try {
    const r = await api('/api/shots', { method: 'POST', body: {} });
    st.shot = r.id;
    if (Array.isArray(r.stages) && r.stages.length) {
      pipelineStages = r.stages;
      for (const name of pipelineStages) stageItem(name);
    }
    root.dataset.shot = r.id;
    step('fired', 'active');
    const early = st.buffer;
    st.buffer = [];
    for (const [kind, d] of early) dispatch(kind, d);
    armWatchdog();
  } catch (e) {
    if (e.sessionLost) { location.reload(); return; }
    if (e.status === 429) { waitProblem(e.retryAfterS || 60); return; }
    problem(e.status === 409 ? 'The booth is still busy with the last photo. Please wait a moment, then try again.'
      : `The photo could not be started: ${e.message}. Please ask the technician.`, { retakeLabel: 'Try again' });
  } finally {
    st.starting = false;
    $('shoot').disabled = false;
  }
}

function retake(auto = false) {
  if (!auto) autoRetakes = 0;
  startShot();
}

/** A capture that did not give a complete set of photos: retake by itself once, then let the person choose. */
function captureProblem(who, { stored }) {
  const what = who ? `${who} did not deliver` : 'The cameras did not deliver the photos';
  if (autoRetakes < MAX_AUTO_RETAKES) {
    autoRetakes += 1;
    problem(`${what} — please stay seated, retaking.`, { canContinue: stored, autoRetakeS: AUTO_RETAKE_S });
  } else {
    problem(stored ? `${what} again. You can continue with these photos, retake, or ask the technician.`
      : `${what} again — please ask the technician.`, { canContinue: stored, retakeLabel: 'Retake' });
  }
}

function toPipeline() {
  st.phase = 'pipeline';
  st.awaitingChoice = false;
  step('stored', 'done');
  step('pipeline', 'active');
  $('progress-title').textContent = 'Building your hair…';
  $('progress-back').hidden = false;
  if (!st.current) { bar(CAPTURE_SHARE); note(st.partial ? 'Some cameras did not deliver; building from the others…' : 'Building your hair…'); }
  show('progress');
  if (st.resultReady) showResult();
  else armWatchdog();
}

const handlers = {
  state(d) {
    armWatchdog();
    if (d.state === 'arming') note('Getting the cameras ready…');
    if (d.state === 'firing') step('fired', 'active');
    if (d.state === 'collecting') { step('fired', 'done'); step('frames', 'active'); note('Photos arriving…'); }
    if (d.state === 'verifying') { step('frames', 'done'); step('verify', 'active'); note('Checking the photos…'); bar(CAPTURE_SHARE); }
    if (d.state === 'storing') { step('verify', 'done'); step('stored', 'active'); }
    if (d.state === 'failed' || d.state === 'aborted') step('stored', 'failed');
  },
  frame(d) {
    armWatchdog();
    st.cams.set(d.serial, d.position);
    $('frame-count').textContent = `${d.received} / ${d.expected}`;
    bar(CAPTURE_SHARE * d.received / Math.max(1, d.expected));
  },
  camera(d) {
    st.cams.set(d.serial, d.position);
    st.failed.set(d.position, d.error);
    note(`Camera ${d.position} did not deliver.`);
  },
  verify(d) {
    armWatchdog();
    step('verify', 'done');
    const failed = Object.keys(d.failed || {});
    if (failed.length) note(`${failed.length} camera(s) did not deliver a usable photo.`);
  },
  stored(d) {
    if (st.stored || st.phase !== 'capture' || st.awaitingChoice) return;
    if (!d.stored) {
      step('stored', 'failed');
      clearTimeout(watchdog);
      captureProblem(whoFailed(d.missing), { stored: false });
      return;
    }
    st.stored = true;
    if (d.status === 'partial') {
      st.partial = true;
      step('stored', 'done');
      clearTimeout(watchdog);
      captureProblem(whoFailed(d.missing), { stored: true });
      return;
    }
    toPipeline();
  },
  checks(d) { // seconds after the photos are stored: a failed check offers the retake, with the reason
    const why = retakeReason(d);
    if (!why || !st.stored || st.checked || st.decided || st.resultShown || st.awaitingChoice) return;
    st.checked = true;
    st.checksFailed = true;
    problem(why, { canContinue: true, retakeLabel: "Let's take that again" });
  },
  pipeline(d) {
    if (!st.stored) return;
    armWatchdog();
    if (d.state === 'queued' && !st.current) note('Waiting for the computer…');
    if (d.state === 'running' && d.stage) stageProgress(d.stage, d.fraction, d.message);
    if (d.state === 'done') {
      for (const li of document.querySelectorAll('#stages li')) { li.dataset.state = 'done'; li.querySelector('.pct').textContent = ''; }
      step('pipeline', 'done');
      if (clock) clock.finish();
      $('time-left').textContent = '';
      bar(1);
      st.resultReady = true;
      if (st.phase === 'pipeline' && !st.awaitingChoice) showResult();
    }
    if (d.state === 'failed') {
      step('pipeline', 'failed');
      if (!st.awaitingChoice) {
        problem('We could not build your hair from these photos. Please stay seated and press Retake.', { retakeLabel: 'Retake' });
      }
    }
    if (d.state === 'deferred') {
      // the queue is full: the photos are stored and will be processed later; waiting here would take too long
      if (st.decided || root.dataset.pipeline === 'deferred') return;
      root.dataset.pipeline = 'deferred';
      step('pipeline', 'failed');
      problem('Processing is behind: your photos are kept, and your hair will be built later. '
        + 'Please ask the technician for it.', { retakeLabel: 'Take a new photo' });
    }
    if (d.state === 'cancelled') {
      if (st.cancelled || st.decided) return; // already said, or this page chose to retake
      st.cancelled = true;
      step('pipeline', 'failed');
      for (const li of document.querySelectorAll('#stages li[data-state="active"]')) li.dataset.state = 'failed';
      root.dataset.pipeline = 'cancelled';
      // it replaces any choice on screen: "continue with these photos" would wait for a job that will never run
      problem('Building your hair was stopped by the technician. Your photos are kept. '
        + 'Please press the button to take a new photo.', { retakeLabel: 'Take a new photo' });
    }
  },
};

function dispatch(kind, d) {
  if (d.shot !== st.shot) return;
  handlers[kind](d);
}

// the idle screen's note follows the queue: a shoot joins it only after its checks, so re-read the health
// (at most twice a second) as checks and pipeline events arrive
let healthTimer = null;
function healthSoon() {
  if (healthTimer !== null) return;
  healthTimer = setTimeout(() => { healthTimer = null; if (root.dataset.phase === 'idle') refreshHealth(); }, 500);
}

function onEvent(kind) {
  return (d) => {
    if (kind === 'dropped') { if (st.shot) resync(); return; }
    if ((kind === 'checks' || kind === 'pipeline') && root.dataset.phase === 'idle') healthSoon();
    if (st.starting && !st.shot) { if (st.buffer.length < 1000) st.buffer.push([kind, d]); return; }
    if (st.shot) dispatch(kind, d);
  };
}

/** Re-read the shot from the daemon when the events went quiet or were lost. */
async function resync() {
  if (!st.shot || st.resultShown || root.dataset.phase === 'done' || root.dataset.phase === 'idle') return;
  let info;
  try {
    info = await api(`/api/shots/${encodeURIComponent(st.shot)}`);
  } catch (e) {
    if (root.dataset.phase === 'progress') {
      problem(`The booth computer does not answer (${e.message}). Please stay seated — press Retake, or ask the technician.`);
    }
    return;
  }
  const shot = st.shot;
  const missing = {};
  for (const c of (info.manifest && info.manifest.cameras) || []) {
    st.cams.set(c.serial, c.position);
    if (c.status !== 'ok') missing[c.serial] = c.error || c.status;
  }
  if (info.where === 'staging') { note('Still taking the photos…'); armWatchdog(); return; }
  if (info.where === 'failed') { handlers.stored({ shot, stored: false, state: info.capture && info.capture.state, missing }); return; }
  if (st.phase === 'capture') handlers.stored({ shot, stored: true, status: info.manifest && info.manifest.status, missing });
  if (info.capture && info.capture.checks) handlers.checks({ shot, ...info.capture.checks });
  const job = (info.pipeline || [])[0];
  if (!job && info.deferred) { handlers.pipeline({ shot, state: 'deferred' }); return; }
  if (!job) { armWatchdog(); return; }
  if (job.state === 'done') handlers.pipeline({ shot, state: 'done' });
  else if (job.state === 'failed') handlers.pipeline({ shot, state: 'failed', error: job.error });
  else if (job.state === 'cancelled') handlers.pipeline({ shot, state: 'cancelled', error: job.error });
  else {
    if (job.progress && job.progress.stage) stageProgress(job.progress.stage, job.progress.fraction, job.progress.message);
    if (root.dataset.phase === 'progress') note('Still working on your hair…');
    armWatchdog();
  }
}

async function showResult() {
  clearTimeout(watchdog);
  if (st.resultShown) return;
  const shot = st.shot;
  let r;
  for (let attempt = 0; ; attempt++) {
    try {
      r = await api(`/web/shots/${encodeURIComponent(shot)}/result`);
      break;
    } catch (e) {
      if (e.sessionLost) { location.reload(); return; }
      if (e.status === 404 && attempt < 5) { await new Promise((ok) => setTimeout(ok, 1000)); continue; }
      problem(`Your hair was built but cannot be shown (${e.message}). Press Retake, or ask the technician.`, { retakeLabel: 'Retake' });
      return;
    }
  }
  if (shot !== st.shot) return;
  st.resultShown = true;
  show('result');
  const ref = $('reference');
  ref.hidden = !r.reference;
  if (r.reference) ref.src = r.reference;
  const missing = r.missing && r.missing.length ? ` (${r.missing.length} camera(s) missing)` : '';
  $('result-note').textContent = `Loading your hairstyle…${missing}`;
  try {
    if (!viewer) viewer = new HairViewer($('viewer'));
    viewer.colours = r.colour ? hairColours(r.colour) : null; // the captured colour, else the viewer's own
    viewer.resize();
    const n = await viewer.load(r.preview || r.hair);
    turnSlowly(viewer);
    const graded = qualityNote(r.quality);
    $('result-note').textContent = `${n.toLocaleString('en')} strands${missing}${graded ? ` — ${graded}` : ''}`;
    if (r.quality) root.dataset.quality = r.quality.band;
    root.dataset.result = 'shown';
  } catch (e) {
    $('result-note').textContent = `Your hairstyle is saved, but this screen cannot draw it (${e.message}).`;
    root.dataset.result = 'error';
  }
}

/** A root-to-tip ramp about the captured hair colour ``[r, g, b]`` (0..255): darker at the root, lighter at the tip. */
function hairColours(rgb) {
  const c = rgb.map((v) => Math.max(0, Math.min(255, Number(v) || 0)) / 255);
  return { root: c.map((v) => 0.55 * v), tip: c.map((v) => Math.min(1, 0.25 + 1.1 * v)) };
}

function toStart() {
  stopTimers();
  autoRetakes = 0;
  st = fresh();
  delete root.dataset.pipeline;
  show('idle');
  refreshHealth();
}

$('shoot').addEventListener('click', () => retake(false));
$('retake-after-problem').addEventListener('click', () => {
  if (st.shot && st.checksFailed && !st.decided) { st.decided = true; decide(st.shot, false); } // the new photos replace these
  retake(false);
});
$('back-to-start').addEventListener('click', () => {
  if (st.shot && st.stored && st.partial && !st.decided) decide(st.shot, false);
  toStart();
});
$('continue-anyway').addEventListener('click', () => { stopTimers(); toPipeline(); });
$('progress-back').addEventListener('click', toStart);
$('keep').addEventListener('click', async () => {
  st.decided = true;
  await decide(st.shot, true);
  stopTimers();
  show('done');
  doneTimer = setTimeout(toStart, DONE_RETURN_MS);
});
$('retake').addEventListener('click', () => {
  st.decided = true;
  decide(st.shot, false);
  retake(false);
});
$('next').addEventListener('click', toStart);

async function refreshHealth() {
  try {
    const h = await api('/api/health');
    let text = '';
    if (!h.running) text = 'The booth is starting…';
    else if (h.calibration_error) text = 'The booth is not ready yet (it needs a calibration) — please ask the technician.';
    else if (h.cameras && h.cameras.usable < h.cameras.configured) {
      text = `${h.cameras.configured - h.cameras.usable} camera(s) need attention — please tell the technician.`;
    } else if (h.busy) text = 'Finishing the previous photo…';
    else if (h.pipeline && h.pipeline.behind) text = 'Processing is behind: new photos are kept and their hair is built later.';
    $('rig-note').textContent = text;
  } catch (e) {
    $('rig-note').textContent = `The booth computer does not answer (${e.message}).`;
  }
}

const kinds = ['state', 'frame', 'camera', 'verify', 'stored', 'checks', 'pipeline', 'dropped'];
events(Object.fromEntries(kinds.map((k) => [k, onEvent(k)])), {
  onError: () => { if (root.dataset.phase === 'idle') $('rig-note').textContent = 'Reconnecting to the booth computer…'; },
  onOpen: () => { if (root.dataset.phase === 'idle') refreshHealth(); else if (st.shot) resync(); },
});
show('idle');
refreshHealth();
