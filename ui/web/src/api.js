// Same-origin calls to the booth computer: /api/* is the daemon's control API (the same routes a token holder
// uses; the page's session stands in for the token), /web/* the pages' own views. Sessions are cookies set by
// the server (a paired booth kiosk, or a console login); state-changing calls carry the CSRF token from the readable
// `hb_csrf` cookie in the X-CSRF-Token header (double submit). Errors come back as {"error": "<one line>"}.
export function csrfToken() {
  const m = document.cookie.match(/(?:^|;\s*)hb_csrf=([^;]+)/);
  return m ? decodeURIComponent(m[1]) : '';
}

export class ApiError extends Error {
  constructor(status, message, retryAfterS = null) {
    super(message);
    this.status = status;
    this.retryAfterS = retryAfterS; // a 429's Retry-After, in seconds (null without one)
  }

  /** The session is gone (daemon restarted, logged out, expired): the page must be reloaded. */
  get sessionLost() {
    return this.status === 401 || (this.status === 403 && /CSRF/i.test(this.message));
  }
}

export async function api(path, { method = 'GET', body = undefined, timeoutMs = 30000 } = {}) {
  const headers = { Accept: 'application/json' };
  if (method !== 'GET') headers['X-CSRF-Token'] = csrfToken();
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  const ctrl = new AbortController();
  const timer = setTimeout(() => ctrl.abort(), timeoutMs);
  let res;
  try {
    res = await fetch(path, {
      method, headers, body: body === undefined ? undefined : JSON.stringify(body), credentials: 'same-origin', signal: ctrl.signal,
    });
  } catch (e) {
    throw new ApiError(0, e.name === 'AbortError' ? 'the booth computer did not answer in time'
      : `the booth computer does not answer (${e.message})`);
  } finally {
    clearTimeout(timer);
  }
  let data = null;
  try { data = await res.json(); } catch (e) { data = null; }
  if (!res.ok) {
    const wait = Number.parseInt(res.headers.get('Retry-After') || '', 10);
    throw new ApiError(res.status, (data && data.error) || res.statusText || `HTTP ${res.status}`, Number.isFinite(wait) ? wait : null);
  }
  return data;
}

/**
 * Subscribe to the daemon's event stream: `handlers[kind](data, event)` for each kind; returns a close function.
 * The browser reconnects by itself and sends Last-Event-ID, so the daemon replays what was missed; a
 * `dropped` event means some were lost and the page must re-read the state.
 */
export function events(handlers, { onOpen = null, onError = null } = {}) {
  const source = new EventSource('/api/events');
  for (const kind of Object.keys(handlers)) {
    source.addEventListener(kind, (ev) => {
      let data = {};
      try { data = JSON.parse(ev.data); } catch (e) { return; }
      handlers[kind](data, ev);
    });
  }
  if (onOpen) source.addEventListener('open', onOpen);
  if (onError) source.addEventListener('error', onError);
  return () => source.close();
}
