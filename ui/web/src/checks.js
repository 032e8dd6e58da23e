// The shot checks (capture.checks) on the pages: the booth's "let's take that again" with the reason in plain
// words, the console's failing cameras marked on the camera grid and a "recalibrate" notice when a camera moved.
// Both pages get the daemon's `checks` event ({shot, ok, failures: [{serial, position, check, message}],
// recalibrate, retake, reason}) and the same summary from a shot's manifest (capture.checks) when they re-read it.

const WHAT = { // what the person in the chair is told, per check (the technician reads the full message)
  focus: 'a camera was out of focus',
  exposure: 'a photo came out too bright or too dark',
  coverage: 'your hair was cut off at the edge of a photo',
  drift: 'a camera has moved',
};

/** The booth's sentence for a failed check summary, or null when it passed (or could not be checked). */
export function retakeReason(summary) {
  if (!summary || summary.ok !== false || !(summary.failures || []).length) return null;
  const kinds = [...new Set(summary.failures.map((f) => f.check))];
  const cams = [...new Set(summary.failures.map((f) => f.position))].sort((a, b) => a - b);
  const why = kinds.map((k) => WHAT[k] || k).join(' and ');
  const who = cams.length > 3 ? `${cams.length} cameras` : `camera${cams.length > 1 ? 's' : ''} ${cams.join(', ')}`;
  return `Let's take that again: ${why} (${who}). Please stay seated.`;
}

// ------------------------------------------------------------------------------------------------ console
let latest = null; // the last shot's summary the console saw

/** Remember a checks summary (an event, or a shot's manifest) and mark the grid at once. */
export function noteChecks(summary, grid) {
  if (!summary || !summary.shot) return;
  latest = summary;
  markGrid(grid);
}

/** Mark the failing cameras of the last checked shot on the camera grid (after every redraw of the grid), and
 * show or hide the recalibrate notice above it. */
export function markGrid(grid) {
  if (!grid) return;
  const failing = new Map();
  for (const f of (latest && latest.failures) || []) {
    if (!failing.has(f.serial)) failing.set(f.serial, []);
    failing.get(f.serial).push(f);
  }
  for (const div of grid.querySelectorAll('.cam')) {
    const fails = failing.get(div.dataset.serial);
    div.querySelector('.check-why')?.remove();
    if (!fails) { delete div.dataset.check; continue; }
    div.dataset.check = fails.map((f) => f.check).join(' ');
    const why = document.createElement('div');
    why.className = 'check-why';
    why.dataset.testid = 'camera-check';
    why.textContent = fails.map((f) => f.message).join('; ');
    div.appendChild(why);
  }
  let notice = document.getElementById('recalibrate-notice');
  if (!notice) {
    notice = document.createElement('p');
    notice.id = 'recalibrate-notice';
    notice.className = 'notice';
    notice.dataset.testid = 'recalibrate-notice';
    grid.parentNode.insertBefore(notice, grid);
  }
  const moved = ((latest && latest.failures) || []).filter((f) => f.check === 'drift');
  notice.hidden = !moved.length;
  notice.textContent = moved.length
    ? `Recalibrate: ${moved.map((f) => `camera ${f.position}`).join(', ')} moved since the calibration `
      + `(shot ${latest.shot}). Run a calibration shoot before the next subject.`
    : '';
}

// ------------------------------------------------------------------------------------------------ result
const BAND_NOTE = { // the self-grade's band (recon.quality.BANDS) in words for the person in the chair
  good: '',
  check: 'The technician may want to look this one over.',
  retake: 'This one did not come out well from the photos — we suggest a retake.',
};

/** A sentence for the result screen from the result's `quality` ({total, band}), or '' for none / good. */
export function qualityNote(quality) {
  return (quality && BAND_NOTE[quality.band]) || '';
}
