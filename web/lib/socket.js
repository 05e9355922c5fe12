// The scene WebSocket `/ws/scene/{id}` of both pages: JSON text messages both ways (welcome,
// state, error, lens-histogram from the server; view and scene events from the page) and binary
// frames from the server, decoded here (crates/protocol/src/frame.rs: magic "VTFR" | u32 LE
// header length | JSON header | image bytes). Reconnects after a drop, with back-off.

import { withToken } from "./api.js";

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

/** The `view` message of a view {width, height, tile?, eye?} (tile and eye only when given). */
function viewMessage(v) {
  const m = { type: "view", width: v.width, height: v.height };
  if (v.tile) m.tile = v.tile;
  if (v.eye) m.eye = v.eye;
  return m;
}

/**
 * A connection to /ws/scene/{id}. Handlers (all optional): onState(state, msg), onFrame(header,
 * bytes), onLensHistogram(msg), onError(text), onClose(event). `client` is this connection's
 * client id (from the welcome), `rev` the newest scene revision received.
 */
export class SceneSocket {
  constructor(id, handlers) {
    this.id = id;
    this.h = handlers;
    this.ws = null;
    this.view = null;
    this.client = null;
    this.rev = 0;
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
      if (this.view) this.send(viewMessage(this.view));
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data !== "string") {
        const f = decodeFrame(ev.data);
        if (f) this.h.onFrame?.(f.header, f.image);
        else this.h.onError?.("received a binary message that is not a frame");
        return;
      }
      let m;
      try {
        m = JSON.parse(ev.data);
      } catch (_) {
        return;
      }
      if (m.type === "welcome" || m.type === "state") {
        if (m.type === "welcome") this.client = m.client;
        this.rev = m.rev;
        this.h.onState?.(m.state, m);
      } else if (m.type === "error") this.h.onError?.(m.message);
      else if (m.type === "lens-histogram") this.h.onLensHistogram?.(m);
    };
    ws.onclose = (ev) => {
      this.h.onClose?.(ev);
      if (this.closed) return;
      setTimeout(() => this.connect(), this.retry);
      this.retry = Math.min(this.retry * 2, 8000);
    };
  }

  get open() {
    return !!this.ws && this.ws.readyState === WebSocket.OPEN;
  }

  /** Whether `msg` (a state message) was caused by an event of this connection. */
  mine(msg) {
    return !!msg && msg.type === "state" && msg.from === this.client;
  }

  /** Declares the view: frames of it follow (a 0×0 view stops them). Sent again after a
   * reconnect; an unchanged view is not sent twice. */
  setView(view) {
    const v = { ...view, width: Math.max(0, Math.round(view.width)), height: Math.max(0, Math.round(view.height)) };
    if (this.view && JSON.stringify(viewMessage(this.view)) === JSON.stringify(viewMessage(v))) return;
    this.view = v;
    this.send(viewMessage(v));
  }

  /** Sends one message (a scene event such as `{type: "rotate", ...}`) when connected. */
  send(obj) {
    if (this.open) this.ws.send(JSON.stringify(obj));
  }

  close() {
    this.closed = true;
    this.ws?.close();
  }
}
