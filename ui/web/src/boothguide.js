// What guides the person in the booth chair (src/booth.js hooks): a 3-2-1 countdown before the cameras fire,
// the pipeline's stages in plain words (never a file name), a progress bar weighted by how long each stage
// takes, with an estimate of the time left, and the result's 3D hair turning beside the photo.
//
// Stage weights: the seconds each stage took on this kiosk's last shots (kept in localStorage, a running mean
// of the last few), else the times measured on the demo shoot (benchmarks/RESULTS.md: segment 24 s, orient 7 s,
// stereo 67 s, cloud 14 s, hairstyle 158 s, export 2 s). The capture itself takes the first CAPTURE_SHARE of the bar.

export const STAGE_WORDS = { // recon.pipeline.STAGES, in words for the person in the chair
  segment: 'Finding your hair in the photos', orient: 'Following the direction of your hair',
  stereo: 'Measuring your hair in 3D', cloud: 'Joining the views into one shape', hairstyle: 'Growing every strand',
  export: 'Saving your hairstyle',
};
export const MEASURED_S = { segment: 24, orient: 7, stereo: 67, cloud: 14, hairstyle: 158, export: 2 };
export const CAPTURE_SHARE = 0.1;
const STORE_KEY = 'hairbooth.stageSeconds';
const KEEP = 5; // shots in the running mean

/** A stage's words: the known ones, else a generic phrase (a stage name may look like a file: never show it). */
export function stageWords(name) {
  return STAGE_WORDS[name] || 'Working on your hair';
}

/** Strip what looks like a file or a path from a pipeline message before the person sees it. */
export function plainMessage(message) {
  if (!message) return '';
  const text = String(message);
  if (/[\\/]|\.[a-z0-9]{2,5}\b|_/i.test(text)) return '';
  return text;
}

function readTimes() {
  try { return JSON.parse(localStorage.getItem(STORE_KEY) || '{}') || {}; } catch (e) { return {}; }
}

/** The seconds each stage is expected to take: this kiosk's recent mean, else the measured default. */
export function stageSeconds(stages) {
  const seen = readTimes();
  const out = {};
  for (const s of stages) {
    const list = Array.isArray(seen[s]) ? seen[s].filter((v) => Number.isFinite(v) && v > 0) : [];
    out[s] = list.length ? list.reduce((a, b) => a + b, 0) / list.length : (MEASURED_S[s] ?? 20);
  }
  return out;
}

/** Remember how long a stage took here (seconds), for the next shots' bar. */
export function recordStage(name, seconds) {
  if (!(seconds > 0) || seconds > 3600) return;
  const all = readTimes();
  all[name] = [...(Array.isArray(all[name]) ? all[name] : []), seconds].slice(-KEEP);
  try { localStorage.setItem(STORE_KEY, JSON.stringify(all)); } catch (e) { /* private mode: defaults next time */ }
}

/**
 * Progress of the pipeline as a share of the whole bar and the seconds left: ``stages`` in order, the current one
 * and its fraction. The share of a stage is its expected seconds over the total; the time left is what remains of
 * the current stage (by its fraction, or by the time already spent in it when that says more) plus the later ones.
 */
export class StageClock {
  constructor(stages) {
    this.stages = [...stages];
    this.expected = stageSeconds(this.stages);
    this.current = null;
    this.started = 0;
  }

  enter(name, now = Date.now()) {
    if (name === this.current) return;
    if (this.current && this.started) recordStage(this.current, (now - this.started) / 1000);
    if (!this.stages.includes(name)) { this.stages.push(name); this.expected = stageSeconds(this.stages); }
    this.current = name;
    this.started = now;
  }

  finish(now = Date.now()) {
    if (this.current && this.started) recordStage(this.current, (now - this.started) / 1000);
    this.current = null;
  }

  /** ``{fraction, leftS}``: the bar's share from the pipeline's start (0..1) and the seconds left. */
  at(name, fraction, now = Date.now()) {
    this.enter(name, now);
    const total = this.stages.reduce((a, s) => a + this.expected[s], 0) || 1;
    const i = this.stages.indexOf(name);
    const before = this.stages.slice(0, i).reduce((a, s) => a + this.expected[s], 0);
    const mine = this.expected[name];
    const f = Math.max(0, Math.min(1, Number.isFinite(fraction) ? fraction : 0));
    const spent = (now - this.started) / 1000;
    // the stage's own fraction when it reports one; when it reports 0 for a long time, the time spent in it
    const done = Math.max(f, Math.min(0.95, spent / Math.max(mine, 1)) * (f > 0 ? 0 : 1));
    const later = this.stages.slice(i + 1).reduce((a, s) => a + this.expected[s], 0);
    const leftS = Math.max(0, mine * (1 - done)) + later;
    return { fraction: (before + done * mine) / total, leftS };
  }
}

/** "about 3 minutes left", "about 40 seconds left", "almost done". */
export function timeLeftWords(seconds) {
  if (!(seconds > 0)) return '';
  if (seconds < 10) return 'almost done';
  if (seconds < 90) return `about ${Math.max(10, Math.round(seconds / 10) * 10)} seconds left`;
  return `about ${Math.round(seconds / 60)} minutes left`;
}

/** Show 3, 2, 1 in ``el`` one step apart (``el.dataset.count`` follows); resolves when it reaches zero. */
export function countdown(el, seconds = 3, stepMs = 1000) {
  return new Promise((done) => {
    let left = seconds;
    const tick = () => {
      el.dataset.count = String(Math.max(left, 0));
      if (left <= 0) { el.textContent = ''; done(); return; }
      el.textContent = String(left);
      left -= 1;
      setTimeout(tick, stepMs);
    };
    tick();
  });
}

/** Turn the viewer's hair slowly about the vertical axis (the orbit controls' auto-rotate) until the person touches it. */
export function turnSlowly(viewer) {
  if (!viewer || !viewer.controls) return;
  viewer.controls.autoRotate = true;
  viewer.controls.autoRotateSpeed = 2.0;
  const stop = () => { viewer.controls.autoRotate = false; };
  viewer.renderer.domElement.addEventListener('pointerdown', stop, { once: true });
  setTimeout(stop, 60000); // then still, so a software-drawn view stops drawing every frame
  viewer.container.dataset.turning = 'true';
}
