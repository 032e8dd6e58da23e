// The viewer's decimated hairstyle (ui/web/preview.py writes it, GET /web/shots/{id}/preview serves it): a few
// thousand strands at a few points each, every strand's captured colour and the fitted head mesh, in one
// little-endian binary of 4-byte-aligned sections. Millimetres, project frame (+y up, +z toward the face).
const MAGIC = 'HBPV';
const HEADER_BYTES = 32;
const FLAG_COLOUR = 1;
const FLAG_HEAD = 2;

/** Whether `buffer` (an ArrayBuffer) holds a preview rather than a .hair file. */
export function isPreview(buffer) {
  if (buffer.byteLength < 4) return false;
  const b = new Uint8Array(buffer, 0, 4);
  return String.fromCharCode(...b) === MAGIC;
}

/**
 * Parse a preview into {points: Float32Array, offsets: Uint32Array (strands + 1), strandColors: Uint8Array
 * (3 sRGB bytes per strand) | null, head: {vertices: Float32Array, faces: Uint32Array} | null, total: strands
 * in the full hairstyle}.
 */
export function parsePreview(buffer) {
  if (buffer.byteLength < HEADER_BYTES || !isPreview(buffer)) throw new Error('not a hairstyle preview');
  const v = new DataView(buffer);
  const version = v.getUint32(4, true);
  if (version !== 1) throw new Error(`unknown preview version ${version}`);
  const n = v.getUint32(8, true);
  const k = v.getUint32(12, true);
  const flags = v.getUint32(16, true);
  const nv = v.getUint32(20, true);
  const nt = v.getUint32(24, true);
  const total = v.getUint32(28, true);
  let at = HEADER_BYTES;
  const take = (bytes) => {
    if (at + bytes > buffer.byteLength) throw new Error('the preview is truncated');
    const start = at;
    at += bytes;
    return start;
  };
  const points = new Float32Array(buffer, take(12 * n * k), 3 * n * k);
  const offsets = new Uint32Array(n + 1);
  for (let i = 0; i <= n; i++) offsets[i] = i * k;
  let strandColors = null;
  if (flags & FLAG_COLOUR) {
    const bytes = 3 * n;
    strandColors = new Uint8Array(buffer, take(bytes + ((4 - (bytes % 4)) % 4)), bytes);
  }
  let head = null;
  if (flags & FLAG_HEAD) {
    const vertices = new Float32Array(buffer, take(12 * nv), 3 * nv);
    const faces = new Uint32Array(buffer, take(12 * nt), 3 * nt);
    head = { vertices, faces };
  }
  return { points, offsets, strandColors, head, total };
}

/** sRGB byte (0..255) → linear [0, 1], for three.js vertex colours (it shades in linear light). */
export function srgbToLinear(byte) {
  const c = byte / 255;
  return c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4;
}
