// Interactive 3D view of a hairstyle: reads the server's decimated preview (./preview.js: strands in their
// captured colour and the fitted head mesh) or Cem Yuksel's .hair format (as hairfit/formats/hair.py writes it),
// and draws every strand as a polyline, darker at the root, over the head, with orbit controls for mouse and
// touch (one finger / left button turns, two fingers / wheel zoom, right button pans).
// Units are millimetres in the project frame (+y up, +z toward the face); the camera starts in front of the face.
// It renders only when something changed (a load, a resize, an orbit move), which keeps a software-rendered
// WebGL (the booth tablet without a GPU, headless tests) from spinning a core.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { isPreview, parsePreview, srgbToLinear } from './preview.js';

const HEADER_BYTES = 128;
const FLAG_SEGMENTS = 1;
const FLAG_POINTS = 2;

/** Parse a .hair file into {points: Float32Array (3 per point, mm), offsets: Uint32Array (strands + 1)}. */
export function parseHair(buffer) {
  if (buffer.byteLength < HEADER_BYTES) throw new Error('.hair file is shorter than its header');
  const view = new DataView(buffer);
  const sig = String.fromCharCode(view.getUint8(0), view.getUint8(1), view.getUint8(2), view.getUint8(3));
  if (sig !== 'HAIR') throw new Error(`not a .hair file (signature ${JSON.stringify(sig)})`);
  const nStrands = view.getUint32(4, true);
  const nPoints = view.getUint32(8, true);
  const flags = view.getUint32(12, true);
  const defaultSegments = view.getUint32(16, true);
  let at = HEADER_BYTES;
  const offsets = new Uint32Array(nStrands + 1);
  if (flags & FLAG_SEGMENTS) {
    if (at + 2 * nStrands > buffer.byteLength) throw new Error('.hair file is truncated (segments)');
    for (let i = 0; i < nStrands; i++) offsets[i + 1] = offsets[i] + view.getUint16(at + 2 * i, true) + 1;
    at += 2 * nStrands;
  } else {
    for (let i = 0; i < nStrands; i++) offsets[i + 1] = offsets[i] + defaultSegments + 1;
  }
  if (!(flags & FLAG_POINTS)) throw new Error('.hair file has no points array');
  if (offsets[nStrands] !== nPoints) throw new Error('.hair segment counts do not add up to the point count');
  if (at + 12 * nPoints > buffer.byteLength) throw new Error('.hair file is truncated (points)');
  const points = new Float32Array(buffer.slice(at, at + 12 * nPoints));
  return { points, offsets };
}

/**
 * Line-segment geometry (pairs of vertices); at most maxStrands strands (evenly thinned). Each strand is drawn in
 * its captured colour (hair.strandColors, sRGB bytes) from 55 % at the root to full at the tip, or without
 * colours on the default root-to-tip ramp.
 */
export function strandGeometry(hair, { maxStrands = 20000, root = [0.16, 0.10, 0.06], tip = [0.78, 0.60, 0.38] } = {}) {
  const { points, offsets, strandColors } = hair;
  const n = offsets.length - 1;
  const stride = Math.max(1, Math.ceil(n / maxStrands));
  let segs = 0;
  for (let s = 0; s < n; s += stride) segs += Math.max(0, offsets[s + 1] - offsets[s] - 1);
  const pos = new Float32Array(segs * 6);
  const col = new Float32Array(segs * 6);
  let k = 0;
  for (let s = 0; s < n; s += stride) {
    const a = offsets[s];
    const m = offsets[s + 1] - a - 1;
    let r0 = root;
    let r1 = tip;
    if (strandColors) {
      const c = [0, 1, 2].map((i) => srgbToLinear(strandColors[3 * s + i]));
      r0 = c.map((x) => 0.55 * x);
      r1 = c;
    }
    for (let j = 0; j < m; j++) {
      for (let e = 0; e < 2; e++) {
        const p = a + j + e;
        const t = (j + e) / Math.max(1, m);
        pos[k] = points[3 * p]; pos[k + 1] = points[3 * p + 1]; pos[k + 2] = points[3 * p + 2];
        col[k] = r0[0] + t * (r1[0] - r0[0]);
        col[k + 1] = r0[1] + t * (r1[1] - r0[1]);
        col[k + 2] = r0[2] + t * (r1[2] - r0[2]);
        k += 3;
      }
    }
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
  g.setAttribute('color', new THREE.BufferAttribute(col, 3));
  g.computeBoundingSphere();
  return g;
}

/**
 * Least-squares sphere through the strand roots (they lie on the scalp): {center: [x, y, z], radius} in mm, or
 * null with fewer than 8 roots or a degenerate fit. Solves |p|² = 2 c·p + (r² − |c|²) by the normal equations.
 */
export function scalpSphere(hair) {
  const { points, offsets } = hair;
  const n = offsets.length - 1;
  if (n < 8) return null;
  const ata = Array.from({ length: 4 }, () => new Float64Array(4));
  const atb = new Float64Array(4);
  const step = Math.max(1, Math.floor(n / 4000));
  for (let s = 0; s < n; s += step) {
    const p = 3 * offsets[s];
    const row = [points[p], points[p + 1], points[p + 2], 1];
    const rhs = row[0] * row[0] + row[1] * row[1] + row[2] * row[2];
    for (let i = 0; i < 4; i++) {
      atb[i] += row[i] * rhs;
      for (let j = 0; j < 4; j++) ata[i][j] += row[i] * row[j];
    }
  }
  // Gaussian elimination with partial pivoting on the 4x4 system
  const m = ata.map((r, i) => [...r, atb[i]]);
  for (let c = 0; c < 4; c++) {
    let piv = c;
    for (let r = c + 1; r < 4; r++) if (Math.abs(m[r][c]) > Math.abs(m[piv][c])) piv = r;
    if (Math.abs(m[piv][c]) < 1e-9) return null;
    [m[c], m[piv]] = [m[piv], m[c]];
    for (let r = 0; r < 4; r++) {
      if (r === c) continue;
      const f = m[r][c] / m[c][c];
      for (let k = c; k < 5; k++) m[r][k] -= f * m[c][k];
    }
  }
  const x = m.map((r, i) => r[4] / r[i]);
  const center = [x[0] / 2, x[1] / 2, x[2] / 2];
  const r2 = x[3] + center[0] ** 2 + center[1] ** 2 + center[2] ** 2;
  if (!(r2 > 0)) return null;
  const radius = Math.sqrt(r2);
  return radius > 40 && radius < 200 ? { center, radius } : null; // a head, in mm; anything else is no scalp
}

/** The fitted head as a lit mesh (hair.head: {vertices, faces} in mm), or null. */
export function headGeometry(hair) {
  if (!hair.head || hair.head.faces.length === 0) return null;
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(hair.head.vertices), 3));
  g.setIndex(new THREE.BufferAttribute(new Uint32Array(hair.head.faces), 1));
  g.computeVertexNormals();
  return g;
}

/** Whether WebGL runs on a software rasteriser (SwiftShader, llvmpipe): then every frame costs a CPU core. */
export function softwareWebGL() {
  try {
    const gl = document.createElement('canvas').getContext('webgl');
    if (!gl) return true;
    const info = gl.getExtension('WEBGL_debug_renderer_info');
    const name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    const lose = gl.getExtension('WEBGL_lose_context');
    if (lose) lose.loseContext();
    return /swiftshader|llvmpipe|softpipe|software/i.test(name);
  } catch (e) {
    return true;
  }
}

/**
 * A container-filling viewer: `new HairViewer(container)`, then `await viewer.load(url)`. On a software
 * rasteriser it drops multisampling, orbit inertia and strands beyond `softwareStrands`, so that each move
 * renders one cheap frame instead of a long damped animation.
 */
export class HairViewer {
  constructor(container, { background = 0xffffff, maxStrands = 20000, softwareStrands = 5000 } = {}) {
    this.container = container;
    this.software = softwareWebGL();
    this.maxStrands = this.software ? Math.min(maxStrands, softwareStrands) : maxStrands;
    container.dataset.renderer = this.software ? 'software' : 'gpu';
    this.renderer = new THREE.WebGLRenderer({ antialias: !this.software, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(this.software ? 1 : Math.min(2, window.devicePixelRatio || 1));
    this.renderer.setClearColor(background);
    container.appendChild(this.renderer.domElement);
    this.renderer.domElement.dataset.testid = 'hair-canvas';
    this.scene = new THREE.Scene();
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0xa8b0ba, 2.4));
    const sun = new THREE.DirectionalLight(0xffffff, 1.2);
    sun.position.set(300, 600, 900);
    this.scene.add(sun);
    this.head = null;
    this.camera = new THREE.PerspectiveCamera(30, 1, 1, 10000);
    this.camera.position.set(0, 60, 900);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = !this.software;
    this.controls.dampingFactor = 0.15;
    this.controls.target.set(0, 0, 0);
    this.lines = null;
    this.strandCount = 0;
    this.frames = 0;
    this._dirty = true;
    this._resize = () => this.resize();
    window.addEventListener('resize', this._resize);
    this.controls.addEventListener('change', () => { this._dirty = true; });
    this.resize();
    const tick = () => {
      this._frame = requestAnimationFrame(tick);
      if (container.offsetParent === null) return; // hidden (another screen is shown): nothing to draw
      const moved = this.controls.update();
      if (moved || this._dirty) {
        this._dirty = false;
        this.renderer.render(this.scene, this.camera);
        this.frames += 1;
        if (this.lines) container.dataset.drawn = String(this.frames);
      }
    };
    tick();
  }

  resize() {
    const w = Math.max(1, this.container.clientWidth);
    const h = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(w, h, true);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this._dirty = true;
  }

  async load(url) {
    this.container.dataset.state = 'loading';
    try {
      const res = await fetch(url, { credentials: 'same-origin' });
      if (!res.ok) throw new Error(`could not load the hairstyle (HTTP ${res.status})`);
      const buffer = await res.arrayBuffer();
      this.show(isPreview(buffer) ? parsePreview(buffer) : parseHair(buffer));
    } catch (e) {
      this.container.dataset.state = 'error';
      throw e;
    }
    return this.strandCount;
  }

  show(hair) {
    if (this.lines) {
      this.scene.remove(this.lines);
      this.lines.geometry.dispose();
      this.lines.material.dispose();
    }
    if (this.head) {
      this.scene.remove(this.head);
      this.head.geometry.dispose();
      this.head.material.dispose();
      this.head = null;
    }
    // ``colours`` ({root, tip} RGB 0..1, e.g. the captured hair colour) replaces the default ramp when set
    const geometry = strandGeometry(hair, { maxStrands: this.maxStrands, ...(this.colours || {}) });
    this.lines = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ vertexColors: true }));
    this.scene.add(this.lines);
    // the fitted head (or, for a bare .hair, a neutral sphere under the roots) hides the strands behind it, so
    // the hairstyle reads as one
    const fitted = headGeometry(hair);
    const scalp = fitted ? null : scalpSphere(hair);
    const skin = new THREE.MeshLambertMaterial({ color: 0xb9c3d0 });
    if (fitted) {
      this.head = new THREE.Mesh(fitted, skin);
      this.scene.add(this.head);
    } else if (scalp) {
      this.head = new THREE.Mesh(new THREE.SphereGeometry(0.96 * scalp.radius, 48, 32), skin);
      this.head.position.set(...scalp.center);
      this.scene.add(this.head);
    }
    this.container.dataset.head = fitted ? 'mesh' : scalp ? String(Math.round(scalp.radius)) : '';
    this.container.dataset.colour = hair.strandColors ? 'captured' : 'default';
    this.strandCount = hair.total || hair.offsets.length - 1;
    const sphere = geometry.boundingSphere;
    if (sphere && sphere.radius > 0) {
      this.controls.target.copy(sphere.center);
      const dist = sphere.radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2));
      this.camera.position.set(sphere.center.x, sphere.center.y + 0.15 * dist, sphere.center.z + dist);
      this.camera.near = dist / 20;
      this.camera.far = dist * 4;
      this.camera.updateProjectionMatrix();
      this.controls.update();
    }
    this.container.dataset.strands = String(this.strandCount);
    this.container.dataset.state = 'shown';
    this._dirty = true;
  }

  dispose() {
    cancelAnimationFrame(this._frame);
    window.removeEventListener('resize', this._resize);
    this.controls.dispose();
    this.renderer.dispose();
  }
}
