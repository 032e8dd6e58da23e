// The console's rig map (ui/web/rigmap.py): the cameras placed around the subject from the rig calibration,
// seen from above (+z, the face, toward the bottom of the map) and from the side (height), each coloured by its
// state from /web/rig (ready, settings differ, error, missing); a click on a camera shows its card.
const esc = (s) => String(s ?? '').replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));
const STATE_COLOUR = { ready: '#2e8b57', differ: '#d49a00', error: '#c0392b', missing: '#7f8c8d', unknown: '#5d6d7e' };
const SIZE = 300;

/** The state a camera's dot shows: error/missing first, then settings that differ, then ready. */
export function camState(cam) {
  if (!cam) return 'unknown';
  if (!cam.ok) return cam.connection === 'missing' ? 'missing' : 'error';
  return cam.differs ? 'differ' : 'ready';
}

function diffText(cam) {
  return Object.entries((cam && cam.settings_differences) || {}).map(([k, v]) => `${k} ${v[1]} (rig ${v[0]})`).join(', ');
}

/** Draw the map into ``root`` from the rig map and the rig's cameras; ``onPick(camera)`` on a click. */
export function drawRigMap(root, map, rigCams, onPick) {
  const places = (map && map.cameras) || [];
  if (!places.length) {
    root.innerHTML = `<p class="note" data-testid="rig-map-empty">no rig map: ${esc((map && map.error) || 'the calibration places no camera')}</p>`;
    return;
  }
  const byPos = new Map(rigCams.map((c) => [c.position, c]));
  const reach = Math.max(...places.map((p) => Math.max(Math.abs(p.centre[0]), Math.abs(p.centre[2]), Math.abs(p.centre[1])))) || 1;
  const half = SIZE / 2 - 16;
  const sx = (v) => SIZE / 2 + (v / reach) * half;
  const dot = (p, u, v, view) => {
    const cam = byPos.get(p.position);
    const state = camState(cam);
    const diffs = diffText(cam);
    const title = `camera ${p.position ?? '?'} (${p.serial ?? p.name}) · ${state}${diffs ? ` · differs: ${diffs}` : ''}`;
    return `<g class="rig-cam" data-testid="${view === 'top' ? `rig-map-camera-${esc(p.position)}` : ''}" data-position="${esc(p.position)}" `
      + `data-state="${state}" tabindex="0"><circle cx="${u.toFixed(1)}" cy="${v.toFixed(1)}" r="7" fill="${STATE_COLOUR[state]}">`
      + `<title>${esc(title)}</title></circle><text x="${u.toFixed(1)}" y="${(v + 3).toFixed(1)}" text-anchor="middle">${esc(p.position ?? '')}</text></g>`;
  };
  // from above: x to the right, +z (the face) down; from the side: z to the right (face right), y up
  const top = places.map((p) => dot(p, sx(p.centre[0]), sx(p.centre[2]), 'top')).join('');
  const side = places.map((p) => dot(p, sx(p.centre[2]), sx(-p.centre[1]), 'side')).join('');
  const subject = `<circle cx="${SIZE / 2}" cy="${SIZE / 2}" r="${(100 / reach) * half}" class="rig-subject"></circle>`;
  const counts = {};
  for (const p of places) { const s = camState(byPos.get(p.position)); counts[s] = (counts[s] || 0) + 1; }
  root.innerHTML = `<div class="rig-maps">
      <figure><svg viewBox="0 0 ${SIZE} ${SIZE}" data-testid="rig-map-top">${subject}
        <text x="${SIZE / 2}" y="${SIZE - 2}" text-anchor="middle" class="rig-label">face</text>${top}</svg><figcaption>from above</figcaption></figure>
      <figure><svg viewBox="0 0 ${SIZE} ${SIZE}" data-testid="rig-map-side">${subject}
        <text x="${SIZE - 2}" y="${SIZE / 2}" text-anchor="end" class="rig-label">face</text>${side}</svg><figcaption>from the side</figcaption></figure>
      <div class="rig-legend" data-testid="rig-map-legend">${Object.entries(STATE_COLOUR).filter(([s]) => counts[s])
    .map(([s, c]) => `<span><i style="background:${c}"></i>${esc(s === 'differ' ? 'settings differ' : s)} ${counts[s]}</span>`).join(' ')}
        <p id="rig-map-pick" class="note" data-testid="rig-map-pick">click a camera for its card</p></div></div>`;
  for (const g of root.querySelectorAll('.rig-cam')) {
    const pick = () => {
      const pos = Number(g.dataset.position);
      const cam = byPos.get(pos);
      const diffs = diffText(cam);
      root.querySelector('#rig-map-pick').textContent = cam
        ? `camera ${pos} (${cam.serial}): ${camState(cam)}${diffs ? ` — settings differ: ${diffs}` : ''}${cam.cause ? ` — ${cam.cause}` : ''}`
        : `camera ${g.dataset.position}: not in the rig`;
      if (onPick) onPick(cam, pos);
    };
    g.addEventListener('click', pick);
    g.addEventListener('keydown', (e) => { if (e.key === 'Enter') pick(); });
  }
  root.dataset.cameras = String(places.length);
}
