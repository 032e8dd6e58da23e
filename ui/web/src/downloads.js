// The console's download buttons for a shoot's exports: each names its format, its size and, on hover, the tool
// it suits (from the summary's exports: {format, url, name, bytes, suits}).
const esc = (s) => String(s ?? '').replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c]));

/** "1.2 MB" for a byte count (decimal units, as file managers show them); '' for null. */
export function humanBytes(n) {
  if (n === null || n === undefined) return '';
  if (n < 1000) return `${n} B`;
  const units = ['kB', 'MB', 'GB'];
  let v = n / 1000;
  let u = 0;
  while (v >= 1000 && u < units.length - 1) { v /= 1000; u += 1; }
  return `${v < 10 ? v.toFixed(1) : Math.round(v)} ${units[u]}`;
}

/** The buttons' HTML for a list of exports. */
export function downloadButtons(exports) {
  return (exports || []).map((e) => `<a class="button small" data-testid="download-${esc(e.format)}" href="${esc(e.url)}" `
    + `download="${esc(e.name)}" title="${esc(e.suits || '')}">${esc(e.format)}`
    + `${e.bytes ? ` <span class="size">${esc(humanBytes(e.bytes))}</span>` : ''}</a>`).join(' ');
}
