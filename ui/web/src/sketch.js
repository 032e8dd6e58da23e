// The console's sketch tool (paper §7): draw strokes, root first, over a shoot's reference photos (front, back,
// sides); save them (the server lifts them onto the shoot's cloud, and the 3D view shows them over the current
// hairstyle); re-fit with them as user examples; look at the re-fit beside the current result; accept it, which
// alone replaces the shoot's hairstyle (ui/web/sketch.py).
import * as THREE from 'three';
import { HairViewer } from './viewer.js';

const esc = (s) => String(s ?? '').replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));
const STROKE_COLOUR = '#e0302a';

export class SketchTool {
  /** ``root``: the element the tool draws into; ``call(path, options)``: the console's API call (shows errors). */
  constructor(root, call) {
    this.root = root;
    this.call = call;
    this.shot = null;
    this.views = [];
    this.strokes = {}; // view name -> [[u, v] ...] pixel polylines, in image pixels
    this.viewer = null;
    this.candidateViewer = null;
    this.timer = null;
    this.strokeLines = null;
  }

  async open(shotId) {
    this.shot = shotId;
    clearTimeout(this.timer);
    let s;
    try { s = await this.call(`/web/shots/${encodeURIComponent(shotId)}/sketch`); } catch (e) {
      this.root.hidden = false;
      this.root.innerHTML = `<p class="note" data-testid="sketch-unavailable">sketching is not available: ${esc(e.message)}</p>`;
      return;
    }
    if (this.shot !== shotId) return;
    this.root.hidden = false;
    this.views = s.views || [];
    this.strokes = {};
    for (const st of (s.strokes && s.strokes.strokes) || []) {
      if (st.view) (this.strokes[st.view] = this.strokes[st.view] || []).push(st.points);
    }
    this.render(s);
  }

  render(s) {
    this.root.innerHTML = `<h3>Sketch strands</h3>
      <p class="note">Draw a few strands from the root down, on two or more photos, where the cameras cannot see the
        hair (the inside of a ponytail or a braid). Save, then re-fit; the re-fit replaces the result only when you accept it.</p>
      <div class="sketch-views">${this.views.map((v, i) => `<figure class="sketch-view" data-testid="sketch-view-${i}" data-view="${esc(v.name)}">
        <div class="sketch-area"><img src="${esc(v.url)}" alt="${esc(v.name)}" draggable="false"><canvas width="${v.width}" height="${v.height}"></canvas></div>
        <figcaption>${esc(v.name)}</figcaption></figure>`).join('')}</div>
      <p class="buttons left">
        <button class="button small" data-testid="sketch-undo">Undo stroke</button>
        <button class="button small" data-testid="sketch-clear">Clear</button>
        <label><input type="checkbox" data-testid="sketch-mirror"> mirror left–right</label>
        <button class="button small" data-testid="sketch-save">Save sketch</button>
        <button class="button small" data-testid="sketch-refit">Re-fit with the sketch</button>
        <button class="button small" data-testid="sketch-accept" hidden>Accept the re-fit</button>
        <span class="note" data-testid="sketch-status"></span></p>
      <div class="row previews">
        <figure><figcaption>Current result and the lifted strokes (red)</figcaption>
          <div class="viewer" data-testid="sketch-3d"></div></figure>
        <figure data-testid="sketch-candidate-figure" hidden><figcaption>Re-fit with the sketch (not yet accepted)</figcaption>
          <div class="viewer" data-testid="sketch-candidate"></div></figure>
      </div>`;
    const q = (id) => this.root.querySelector(`[data-testid="${id}"]`);
    this.mirror = q('sketch-mirror');
    this.mirror.checked = Boolean(s.strokes && s.strokes.mirror);
    for (const fig of this.root.querySelectorAll('.sketch-view')) this.bindCanvas(fig);
    q('sketch-undo').addEventListener('click', () => this.undo());
    q('sketch-clear').addEventListener('click', () => { this.strokes = {}; this.redrawAll(); });
    q('sketch-save').addEventListener('click', () => this.save());
    q('sketch-refit').addEventListener('click', () => this.refit());
    q('sketch-accept').addEventListener('click', () => this.accept());
    if (this.viewer) this.viewer.dispose();
    if (this.candidateViewer) this.candidateViewer.dispose();
    this.viewer = new HairViewer(q('sketch-3d'));
    this.candidateViewer = null;
    this.strokeLines = null;
    if (s.current) this.viewer.load(s.current).then(() => this.showLifted(s.lifted || [])).catch(() => {});
    else this.showLifted(s.lifted || []);
    if (s.lift_error) this.say(`the saved sketch cannot be lifted: ${s.lift_error}`);
    this.redrawAll();
    this.follow(s);
  }

  say(text) {
    const el = this.root.querySelector('[data-testid="sketch-status"]');
    if (el) el.textContent = text;
  }

  bindCanvas(fig) {
    const canvas = fig.querySelector('canvas');
    const name = fig.dataset.view;
    let current = null;
    const at = (ev) => {
      const r = canvas.getBoundingClientRect();
      return [((ev.clientX - r.left) / r.width) * canvas.width, ((ev.clientY - r.top) / r.height) * canvas.height];
    };
    canvas.addEventListener('pointerdown', (ev) => {
      ev.preventDefault();
      canvas.setPointerCapture(ev.pointerId);
      current = [at(ev)];
      (this.strokes[name] = this.strokes[name] || []).push(current);
    });
    canvas.addEventListener('pointermove', (ev) => {
      if (!current) return;
      const p = at(ev);
      const last = current[current.length - 1];
      if (Math.hypot(p[0] - last[0], p[1] - last[1]) >= 3) { current.push(p); this.redraw(fig); }
    });
    const end = () => {
      if (current && current.length < 2) this.strokes[name].pop();
      current = null;
      this.redraw(fig);
    };
    canvas.addEventListener('pointerup', end);
    canvas.addEventListener('pointercancel', end);
  }

  redraw(fig) {
    const canvas = fig.querySelector('canvas');
    const ctx = canvas.getContext('2d');
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.lineWidth = Math.max(2, canvas.width / 250);
    ctx.strokeStyle = STROKE_COLOUR;
    ctx.fillStyle = STROKE_COLOUR;
    const list = this.strokes[fig.dataset.view] || [];
    for (const st of list) {
      ctx.beginPath();
      st.forEach(([u, v], i) => (i ? ctx.lineTo(u, v) : ctx.moveTo(u, v)));
      ctx.stroke();
      ctx.beginPath();
      ctx.arc(st[0][0], st[0][1], 2 * ctx.lineWidth, 0, 2 * Math.PI); // the root
      ctx.fill();
    }
    fig.dataset.strokes = String(list.length);
  }

  redrawAll() {
    for (const fig of this.root.querySelectorAll('.sketch-view')) this.redraw(fig);
  }

  undo() {
    // the last stroke drawn on any view: the longest-lived list's tail is as good as a global order here
    const names = Object.keys(this.strokes).filter((n) => this.strokes[n].length);
    if (!names.length) return;
    this.strokes[names[names.length - 1]].pop();
    this.redrawAll();
  }

  file() {
    const strokes = [];
    for (const v of this.views) {
      for (const st of this.strokes[v.name] || []) strokes.push({ view: v.name, points: st.map(([u, w]) => [Math.round(u * 10) / 10, Math.round(w * 10) / 10]) });
    }
    return { version: 1, mirror: this.mirror.checked, strokes };
  }

  showLifted(lines) {
    if (this.strokeLines) { this.viewer.scene.remove(this.strokeLines); this.strokeLines.geometry.dispose(); }
    const pos = [];
    for (const line of lines) {
      for (let i = 0; i + 1 < line.length; i++) pos.push(...line[i], ...line[i + 1]);
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(pos, 3));
    this.strokeLines = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: 0xe0302a, depthTest: false }));
    this.strokeLines.renderOrder = 10;
    this.viewer.scene.add(this.strokeLines);
    this.viewer._dirty = true;
    this.viewer.container.dataset.lifted = String(lines.length);
  }

  async save() {
    const body = this.file();
    if (!body.strokes.length) { this.say('draw at least one stroke first'); return false; }
    this.say('lifting the strokes onto the cloud…');
    let r;
    try { r = await this.call(`/web/shots/${encodeURIComponent(this.shot)}/sketch`, { method: 'POST', body }); } catch (e) {
      this.say(`not saved: ${e.message}`);
      return false;
    }
    this.showLifted(r.lifted || []);
    this.say(`saved: ${body.strokes.length} stroke(s) lifted to 3D`);
    return true;
  }

  async refit() {
    if (!(await this.save())) return;
    try { await this.call(`/web/shots/${encodeURIComponent(this.shot)}/sketch/refit`, { method: 'POST', body: {} }); } catch (e) {
      this.say(`re-fit refused: ${e.message}`);
      return;
    }
    this.poll();
  }

  async poll() {
    const id = this.shot;
    let s;
    try { s = await this.call(`/web/shots/${encodeURIComponent(id)}/sketch`); } catch (e) { return; }
    if (this.shot === id) this.follow(s);
  }

  follow(s) {
    const job = s.job;
    const accept = this.root.querySelector('[data-testid="sketch-accept"]');
    this.root.dataset.job = job ? job.state : '';
    if (job && job.state === 'running') {
      this.say(`re-fitting: ${job.stage} ${Math.round(100 * (job.fraction || 0))} %`);
      clearTimeout(this.timer);
      this.timer = setTimeout(() => this.poll(), 700);
    } else if (job && job.state === 'failed') {
      this.say(`the re-fit failed: ${job.error}`);
    } else if (s.candidate) {
      this.say('re-fitted: compare, then accept (the current result stays until you do)');
    } else if (s.accepted) {
      this.say(`accepted ${new Date(s.accepted.accepted_at).toLocaleString()}`);
    }
    accept.hidden = !s.candidate || Boolean(job && job.state === 'running');
    const fig = this.root.querySelector('[data-testid="sketch-candidate-figure"]');
    fig.hidden = !s.candidate;
    if (s.candidate && !(job && job.state === 'running')) {
      if (!this.candidateViewer) this.candidateViewer = new HairViewer(this.root.querySelector('[data-testid="sketch-candidate"]'));
      this.candidateViewer.resize();
      this.candidateViewer.load(`${s.candidate}?t=${Date.now()}`).catch(() => {});
    }
  }

  async accept() {
    let r;
    try { r = await this.call(`/web/shots/${encodeURIComponent(this.shot)}/sketch/accept`, { method: 'POST', body: {} }); } catch (e) {
      this.say(`not accepted: ${e.message}`);
      return;
    }
    this.root.dataset.accepted = 'true';
    this.say(`accepted: the shoot's hairstyle is now the re-fit (${r.strands} strands)`);
    this.root.querySelector('[data-testid="sketch-accept"]').hidden = true;
    this.root.querySelector('[data-testid="sketch-candidate-figure"]').hidden = true;
    await this.viewer.load(`${r.hair}?t=${Date.now()}`).catch(() => {});
    if (this.onAccepted) this.onAccepted(this.shot);
  }
}
