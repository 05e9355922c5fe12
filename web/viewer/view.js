// The view the 3D canvas asks frames for (store part `view`, the `view` message of
// crates/protocol/src/scene.rs: {width, height, tile?, eye?}): the canvas's device pixels, at
// most ~2.3 Mpixel, or the size `?view=WxH` fixes (benchmarks; the canvas shows it scaled to its
// box). For a wall, `?tile=x,y,full_width,full_height` makes the page one tile of a larger
// virtual frame (its view is the width × height window at x, y) and `?eye=left|right` one eye of
// a stereo pair. Without them the view is the whole frame, mono. `toFrame` / `fromFrame` map
// between fractions of the canvas and of the virtual frame (the identity without a tile), so
// that the trackball, pan, probe and overlay act on the whole frame.

import { param } from "../lib/api.js";

const MAX_PIXELS = 1920 * 1200;

/** The view options of the page URL: {forced: [w, h] | null, tile, eye, errors: [text]}. */
function urlOptions() {
  const errors = [];
  const v = param("view");
  const m = /^(\d+)x(\d+)$/.exec(v || "");
  if (v && !m) errors.push(`?view=${v}: expected WxH (whole numbers, e.g. 800x600)`);
  const forced = m ? [Math.max(1, parseInt(m[1], 10)), Math.max(1, parseInt(m[2], 10))] : null;
  let tile = null;
  const t = param("tile");
  if (t) {
    const n = t.split(",").map((s) => (/^\s*\d+\s*$/.test(s) ? parseInt(s, 10) : NaN));
    if (n.length === 4 && n.every(Number.isFinite) && n[2] >= 1 && n[3] >= 1)
      tile = { x: n[0], y: n[1], full_width: n[2], full_height: n[3] };
    else errors.push(`?tile=${t}: expected x,y,full_width,full_height (whole numbers, full sizes at least 1); showing the whole frame`);
  }
  let eye = null;
  const e = param("eye");
  if (e === "left" || e === "right") eye = e;
  else if (e) errors.push(`?eye=${e}: expected left or right; showing mono`);
  return { forced, tile, eye, errors };
}

/** Keeps the store's `view` in step with the canvas's size (and the URL's view options). */
export function setupView(store, canvas) {
  const opts = urlOptions();
  if (opts.errors.length) store.set({ error: opts.errors.join("; ") });
  const declare = () => {
    const r = canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    let w = Math.max(1, Math.round(r.width * dpr));
    let h = Math.max(1, Math.round(r.height * dpr));
    if (opts.forced) [w, h] = opts.forced;
    else if (w * h > MAX_PIXELS) {
      const k = Math.sqrt(MAX_PIXELS / (w * h));
      w = Math.round(w * k);
      h = Math.round(h * k);
    }
    const view = { width: w, height: h };
    if (opts.tile) view.tile = opts.tile;
    if (opts.eye) view.eye = opts.eye;
    store.set({ view });
  };
  new ResizeObserver(declare).observe(canvas);
  declare();
}

/** The virtual frame's size in pixels: the tile's frame, or the view itself. */
export function frameSize(view) {
  return view.tile ? [view.tile.full_width, view.tile.full_height] : [view.width, view.height];
}

/** Fractions of the canvas (x from the left, y from the top) → fractions of the virtual frame. */
export function toFrame(view, fx, fy) {
  const t = view.tile;
  if (!t) return [fx, fy];
  return [(t.x + fx * view.width) / t.full_width, (t.y + fy * view.height) / t.full_height];
}

/** Fractions of the virtual frame → fractions of the canvas (the inverse of `toFrame`). */
export function fromFrame(view, gx, gy) {
  const t = view.tile;
  if (!t) return [gx, gy];
  return [(gx * t.full_width - t.x) / view.width, (gy * t.full_height - t.y) / view.height];
}

/** The virtual frame's aspect (width / height) for a canvas box of aspect `canvasAspect`. */
export function frameAspect(view, canvasAspect) {
  const t = view.tile;
  if (!t) return canvasAspect;
  return (canvasAspect * (t.full_width / view.width)) / (t.full_height / view.height);
}
