// Shared helpers of the Voltile web pages: the access token carried from the page URL, JSON API
// calls with readable errors, the scene WebSocket (JSON text messages + binary frames) and the
// binary frame decoder (magic "VTFR" | u32 LE header length | JSON header | image bytes).

const params = new URLSearchParams(location.search);

/** The access token of the page URL (`?token=`), if any. */
export const token = params.get("token");

/** A query parameter of the page URL. */
export function param(name) {
  return params.get(name);
}

/** Adds the access token to an API path. */
export function withToken(path) {
  if (!token) return path;
  return path + (path.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token);
}

/** Fetches an API path; throws an Error whose message is the server's `{"error": ...}` text. */
export async function api(path, options = {}) {
  const r = await fetch(withToken(path), options);
  if (!r.ok) {
    let msg = `${options.method || "GET"} ${path}: HTTP ${r.status}`;
    try {
      const j = await r.json();
      if (j && j.error) msg = j.error;
    } catch (_) { /* not JSON */ }
    throw new Error(msg);
  }
  return r;
}

export async function apiJson(path, options = {}) {
  return (await api(path, options)).json();
}

/** Replaces the page URL's query so that it names the scene (a pasted link reopens it). */
export function rememberScene(id) {
  const p = new URLSearchParams(location.search);
  p.set("scene", id);
  p.delete("dataset");
  history.replaceState(null, "", location.pathname + "?" + p.toString());
}

/** Creates a scene for `dataset` (or the store's first one); returns its id. */
export async function createScene(dataset) {
  const body = dataset ? { dataset } : {};
  const j = await apiJson("/api/scenes", {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body),
  });
  return j.id;
}

const MAGIC = [0x56, 0x54, 0x46, 0x52]; // "VTFR"
const decoder = new TextDecoder();

/** Splits a binary frame message into its JSON header and image bytes (null when malformed). */
export function decodeFrame(buf) {
  if (buf.byteLength < 8) return null;
  const b = new Uint8Array(buf);
  for (let i = 0; i < 4; i++) if (b[i] !== MAGIC[i]) return null;
  const n = new DataView(buf).getUint32(4, true);
  if (8 + n > buf.byteLength) return null;
  let header;
  try {
    header = JSON.parse(decoder.decode(b.subarray(8, 8 + n)));
  } catch (_) {
    return null;
  }
  return { header, image: b.subarray(8 + n) };
}

/**
 * A connection to /ws/scene/{id}. Callbacks: onState(state, msg), onFrame(header, bytes),
 * onError(text), onClose(). Reconnects after a drop, with back-off.
 */
export class SceneSocket {
  constructor(id, handlers) {
    this.id = id;
    this.h = handlers;
    this.ws = null;
    this.view = null;
    this.client = null;
    this.rev = 0;
    this.state = null;
    this.retry = 500;
    this.closed = false;
    this.connect();
  }

  connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${location.host}${withToken("/ws/scene/" + encodeURIComponent(this.id))}`);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.retry = 500;
      if (this.view) this.sendRaw({ type: "view", width: this.view[0], height: this.view[1] });
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") {
        let m;
        try {
          m = JSON.parse(ev.data);
        } catch (_) {
          return;
        }
        if (m.type === "welcome") {
          this.client = m.client;
          this.rev = m.rev;
          this.state = m.state;
          this.h.onState?.(m.state, m);
        } else if (m.type === "state") {
          this.rev = m.rev;
          this.state = m.state;
          this.h.onState?.(m.state, m);
        } else if (m.type === "error") {
          this.h.onError?.(m.message);
        } else if (m.type === "lens-histogram") {
          this.h.onLensHistogram?.(m);
        }
      } else {
        const f = decodeFrame(ev.data);
        if (f) this.h.onFrame?.(f.header, f.image);
        else this.h.onError?.("received a binary message that is not a frame");
      }
    };
    ws.onclose = (ev) => {
      this.h.onClose?.(ev);
      if (this.closed) return;
      setTimeout(() => this.connect(), this.retry);
      this.retry = Math.min(this.retry * 2, 8000);
    };
  }

  get open() {
    return this.ws && this.ws.readyState === WebSocket.OPEN;
  }

  sendRaw(obj) {
    if (this.open) this.ws.send(JSON.stringify(obj));
  }

  /** Declares the view size: frames of that size follow (0×0 stops them). */
  setView(width, height) {
    const w = Math.max(0, Math.round(width));
    const h = Math.max(0, Math.round(height));
    if (this.view && this.view[0] === w && this.view[1] === h) return;
    this.view = [w, h];
    this.sendRaw({ type: "view", width: w, height: h });
  }

  /** Sends one scene event (`{type: "rotate", ...}`). */
  send(ev) {
    this.sendRaw(ev);
  }

  close() {
    this.closed = true;
    this.ws?.close();
  }
}

/** Opens the page's scene: `?scene=` when given, else a new one for `?dataset=` (or the first). */
export async function openScene() {
  let id = param("scene");
  if (id) {
    // A link to a scene that no longer exists (e.g. the server restarted): start a new one.
    try {
      await apiJson("/api/scenes/" + encodeURIComponent(id));
    } catch (e) {
      console.warn(`scene ${id}: ${e.message}; opening a new scene`);
      id = null;
    }
  }
  if (!id) {
    id = await createScene(param("dataset"));
    rememberScene(id);
  }
  return id;
}
