// Capture nodes in the console (issue 21): the node column of the camera grid and the node table.
// Small on purpose: console.js calls nodeCell() per camera and renderNodes() after each rig refresh.

function esc(v) {
  return String(v ?? '').replace(/[&<>"']/g, (ch) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[ch]));
}

// " · node2" after the camera's bus, for a camera on a capture node ("" for a camera on the booth host)
export function nodeCell(c) {
  return c.node ? ` · <span class="node" data-testid="camera-node">${esc(c.node)}</span>` : '';
}

function rate(v) {
  return v == null ? '–' : `${Number(v).toFixed(1)} MB/s`;
}

// one row per node: state, cameras online, clock offset, frames fetched, mean and last transfer rate
export function renderNodes(rig, el) {
  if (!el) return;
  const nodes = rig.nodes || [];
  el.hidden = nodes.length === 0;
  if (!nodes.length) { el.innerHTML = ''; return; }
  const rows = nodes.map((n) => {
    const clock = n.clock ? `${(n.clock.offset_s * 1000).toFixed(1)} ± ${(n.clock.uncertainty_s * 1000).toFixed(1)} ms` : '–';
    const state = n.state === 'up' ? 'up' : `<span class="why">down</span>${n.last_error ? ` — ${esc(n.last_error)}` : ''}`;
    return `<tr data-testid="node-${esc(n.name)}" data-state="${esc(n.state)}"><td>${esc(n.name)}</td><td>${esc(n.url)}</td>`
      + `<td>${state}</td><td>${esc(n.online)}/${esc(n.cameras)}</td><td>${clock}</td><td>${esc(n.frames)} (${esc(n.mb)} MB)</td>`
      + `<td>${rate(n.mean_mb_s)}</td><td>${rate(n.last_mb_s)}</td></tr>`;
  }).join('');
  el.innerHTML = '<table class="nodes"><thead><tr><th>node</th><th>address</th><th>state</th><th>cameras online</th>'
    + '<th>clock offset</th><th>frames fetched</th><th>mean rate</th><th>last frame</th></tr></thead>'
    + `<tbody>${rows}</tbody></table>`;
}
