// The Voltile viewer page: picks a dataset, creates or joins a scene (?scene=ID), shows the
// server-rendered 3D frames of the scene WebSocket, turns mouse / touch / keyboard input into
// scene events, and draws three synchronized slice panels from region reads.
// `window.voltile` exposes the live counters for scripts and the browser tests.

import { api, apiJson, openScene, createScene, rememberScene, SceneSocket, withToken, param } from "./common.js";

const $ = (id) => document.getElementById(id);
const canvas = $("canvas");
const ctx = canvas.getContext("2d");
const statusEl = $("status");

const V = (window.voltile = {
  scene: null,
  state: null,
  frames: 0,
  lastHeader: null,
  lastError: null,
  sliceLoads: 0,
  socket: null,
});

let info = null; // dataset info of the scene's dataset
const frameTimes = []; // arrival times of the last frames, for fps
let drawing = false; // a frame is being decoded
let queued = null; // the newest frame that arrived while decoding

// ---------------------------------------------------------------- status line

function fmt(ms) {
  return ms >= 100 ? ms.toFixed(0) : ms.toFixed(1);
}

function updateStatus() {
  const h = V.lastHeader;
  const now = performance.now();
  while (frameTimes.length && now - frameTimes[0] > 2000) frameTimes.shift();
  const fps = frameTimes.length > 1 ? ((frameTimes.length - 1) * 1000) / (frameTimes[frameTimes.length - 1] - frameTimes[0]) : 0;
  let s = "";
  if (h) {
    const t = h.timings;
    s =
      `frame ${h.seq} rev ${h.rev} ${h.width}×${h.height} ${h.format}${h.refined ? " refined" : ""}` +
      ` scale ${h.image_scale.toFixed(2)} spv ${h.samples_per_voxel.toFixed(2)}` +
      ` level ${h.context_level}${h.lens_level != null ? "/" + h.lens_level : ""}` +
      ` | read ${fmt(t.read_ms)} transfer ${fmt(t.transfer_ms)} hist ${fmt(t.histogram_ms)}` +
      ` render ${fmt(t.render_ms)} encode ${fmt(t.encode_ms)} ms | ${fps.toFixed(1)} fps`;
  } else {
    s = V.socket && V.socket.open ? "connected, waiting for the first frame…" : "connecting…";
  }
  if (V.lastError) s += "  ⚠ " + V.lastError;
  statusEl.textContent = s;
  statusEl.classList.toggle("error", !!V.lastError && !h);
}
setInterval(updateStatus, 500);

// ---------------------------------------------------------------- frames

function drawFrame(header, bytes) {
  if (drawing) {
    queued = [header, bytes];
    return;
  }
  drawing = true;
  const blob = new Blob([bytes], { type: header.format === "png" ? "image/png" : "image/jpeg" });
  createImageBitmap(blob)
    .then((bmp) => {
      if (canvas.width !== viewSize[0] || canvas.height !== viewSize[1]) {
        canvas.width = viewSize[0];
        canvas.height = viewSize[1];
      }
      ctx.imageSmoothingEnabled = true;
      ctx.drawImage(bmp, 0, 0, canvas.width, canvas.height);
      bmp.close();
      V.frames += 1;
      V.lastHeader = header;
      frameTimes.push(performance.now());
      updateStatus();
    })
    .catch((e) => {
      V.lastError = "cannot decode frame: " + e;
    })
    .finally(() => {
      drawing = false;
      if (queued) {
        const [h, b] = queued;
        queued = null;
        drawFrame(h, b);
      }
    });
}

// The view size declared to the server: the canvas's device pixels, at most ~2.3 Mpixel.
let viewSize = [0, 0];
function declareView() {
  const r = canvas.getBoundingClientRect();
  let dpr = window.devicePixelRatio || 1;
  let w = Math.max(1, Math.round(r.width * dpr));
  let h = Math.max(1, Math.round(r.height * dpr));
  const max = 1920 * 1200;
  if (w * h > max) {
    const k = Math.sqrt(max / (w * h));
    w = Math.round(w * k);
    h = Math.round(h * k);
  }
  viewSize = [w, h];
  V.socket?.setView(w, h);
}
new ResizeObserver(declareView).observe(canvas);

// ---------------------------------------------------------------- sending events (coalesced)

let pending = { rotate: null, pan: null, zoom: 1 };
let flushScheduled = false;

function schedule() {
  if (flushScheduled) return;
  flushScheduled = true;
  // rAF does not run in hidden tabs: fall back to a timer.
  const go = () => {
    if (!flushScheduled) return;
    flushScheduled = false;
    flush();
  };
  requestAnimationFrame(go);
  setTimeout(go, 50);
}

function flush() {
  const s = V.socket;
  if (!s) return;
  if (pending.rotate) {
    const { from, to } = pending.rotate;
    if (from[0] !== to[0] || from[1] !== to[1]) s.send({ type: "rotate", from, to });
    pending.rotate = null;
  }
  if (pending.pan) {
    s.send({ type: "pan", dx: pending.pan[0], dy: pending.pan[1], aspect: canvas.clientWidth / Math.max(1, canvas.clientHeight) });
    pending.pan = null;
  }
  if (pending.zoom !== 1) {
    s.send({ type: "zoom", factor: pending.zoom });
    pending.zoom = 1;
  }
}

function send(ev) {
  flush();
  V.socket?.send(ev);
}

// ---------------------------------------------------------------- pointer / touch input

/** Normalized window coordinates: x right, y up, [-1, 1]. */
function ndc(e) {
  const r = canvas.getBoundingClientRect();
  return [((e.clientX - r.left) / r.width) * 2 - 1, 1 - ((e.clientY - r.top) / r.height) * 2];
}

const pointers = new Map(); // pointerId -> {x, y}
let dragMode = null; // "rotate" | "pan"
let last = null;
let pinch = null; // {dist, cx, cy}

canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("pointerdown", (e) => {
  canvas.focus();
  canvas.setPointerCapture(e.pointerId);
  pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
  if (pointers.size === 1) {
    dragMode = e.button === 2 || e.button === 1 || e.shiftKey ? "pan" : "rotate";
    last = e;
  } else if (pointers.size === 2) {
    dragMode = "pinch";
    pinch = pinchGeom();
  }
  canvas.style.cursor = "grabbing";
});

function pinchGeom() {
  const [a, b] = [...pointers.values()];
  return { dist: Math.hypot(a.x - b.x, a.y - b.y), cx: (a.x + b.x) / 2, cy: (a.y + b.y) / 2 };
}

canvas.addEventListener("pointermove", (e) => {
  if (!pointers.has(e.pointerId)) return;
  pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
  const r = canvas.getBoundingClientRect();
  if (dragMode === "pinch" && pointers.size >= 2) {
    const g = pinchGeom();
    if (pinch.dist > 0 && g.dist > 0) pending.zoom *= g.dist / pinch.dist;
    addPan((g.cx - pinch.cx) / r.width, -(g.cy - pinch.cy) / r.height);
    pinch = g;
    schedule();
    return;
  }
  if (!last) return;
  if (dragMode === "rotate") {
    const from = pending.rotate ? pending.rotate.from : ndc(last);
    pending.rotate = { from, to: ndc(e) };
  } else if (dragMode === "pan") {
    addPan((e.clientX - last.clientX) / r.width, -(e.clientY - last.clientY) / r.height);
  }
  last = e;
  schedule();
});

function addPan(dx, dy) {
  if (!pending.pan) pending.pan = [0, 0];
  pending.pan[0] += dx;
  pending.pan[1] += dy;
}

function endPointer(e) {
  pointers.delete(e.pointerId);
  if (pointers.size === 0) {
    dragMode = null;
    last = null;
    pinch = null;
    canvas.style.cursor = "";
    flush();
  } else if (pointers.size === 1) {
    // From pinch back to one finger: continue as a rotation from here.
    dragMode = "rotate";
    const p = [...pointers.values()][0];
    last = { clientX: p.x, clientY: p.y };
  }
}
canvas.addEventListener("pointerup", endPointer);
canvas.addEventListener("pointercancel", endPointer);

canvas.addEventListener(
  "wheel",
  (e) => {
    e.preventDefault();
    const unit = e.deltaMode === 1 ? 16 : e.deltaMode === 2 ? 400 : 1;
    pending.zoom *= Math.exp(-(e.deltaY * unit) / 500);
    schedule();
  },
  { passive: false },
);

// ---------------------------------------------------------------- keyboard

function lensStep() {
  const st = V.state;
  if (!st || !st.lens) return [1, 1, 1];
  const l = st.lens;
  return [0, 1, 2].map((a) => Math.max(1, Math.round((l.max[a] - l.min[a]) / 4)));
}

canvas.addEventListener("keydown", (e) => {
  const st = V.state;
  const step = lensStep();
  let handled = true;
  if (e.shiftKey && e.key.startsWith("Arrow")) {
    // Shift + arrows orbit the camera.
    const d = { ArrowLeft: [-5, 0], ArrowRight: [5, 0], ArrowUp: [0, 5], ArrowDown: [0, -5] }[e.key];
    send({ type: "orbit", dx_degrees: d[0], dy_degrees: d[1] });
  } else if (e.key === "ArrowLeft") send({ type: "move-lens", delta: [-step[0], 0, 0] });
  else if (e.key === "ArrowRight") send({ type: "move-lens", delta: [step[0], 0, 0] });
  else if (e.key === "ArrowUp") send({ type: "move-lens", delta: [0, step[1], 0] });
  else if (e.key === "ArrowDown") send({ type: "move-lens", delta: [0, -step[1], 0] });
  else if (e.key === "PageUp") send({ type: "move-lens", delta: [0, 0, step[2]] });
  else if (e.key === "PageDown") send({ type: "move-lens", delta: [0, 0, -step[2]] });
  else if (e.key === "+" || e.key === "=") send({ type: "resize-lens", factor: 1.25 });
  else if (e.key === "-" || e.key === "_") send({ type: "resize-lens", factor: 0.8 });
  else if (e.key === "z") send({ type: "zoom", factor: 1.2 });
  else if (e.key === "Z") send({ type: "zoom", factor: 1 / 1.2 });
  else handled = false;
  if (handled) e.preventDefault();
  void st;
});

// ---------------------------------------------------------------- controls

function qualityFromControls() {
  const q = V.state ? { ...V.state.quality } : { adaptive: true, target_ms: 60 };
  q.adaptive = $("adaptive").checked;
  q.image_scale = parseFloat($("scale").value);
  q.samples_per_voxel = parseFloat($("spv").value);
  return q;
}

function modeFromControls() {
  const m = $("mode").value;
  if (m === "isosurface") {
    let v = parseFloat($("iso").value);
    if (!Number.isFinite(v)) v = info ? (info.value_range[0] + info.value_range[1]) / 2 : 0;
    return { mode: "isosurface", value: v };
  }
  return { mode: m };
}

$("mode").addEventListener("change", () => send({ type: "set-mode", mode: modeFromControls() }));
$("iso").addEventListener("change", () => send({ type: "set-mode", mode: modeFromControls() }));
$("shading").addEventListener("change", () => send({ type: "set-shading", enabled: $("shading").checked }));
for (const id of ["adaptive", "scale", "spv"])
  $(id).addEventListener("change", () => send({ type: "set-quality", quality: qualityFromControls() }));
$("preset").addEventListener("change", () => {
  const p = $("preset").value;
  if (p) send({ type: "set-preset", preset: p === "ct" ? "ct-bone-skin" : p });
  $("preset").value = "";
});
$("lens-on").addEventListener("change", () => {
  if (!V.state) return;
  if ($("lens-on").checked) {
    const d = [V.state.dims.x, V.state.dims.y, V.state.dims.z];
    const min = d.map((n) => Math.max(0, Math.floor(n / 2) - Math.max(1, Math.floor(n / 8))));
    const max = d.map((n, a) => Math.min(n, Math.max(min[a] + 1, Math.floor(n / 2) + Math.max(1, Math.floor(n / 8)))));
    send({ type: "set-lens", region: { min, max } });
  } else send({ type: "set-lens", region: null });
});
$("slices-3d").addEventListener("change", () => {
  if (!V.state) return;
  send({ type: "set-slices", slices: { ...V.state.slices, show_in_3d: $("slices-3d").checked } });
});
$("time").addEventListener("input", () => send({ type: "set-time", t: parseInt($("time").value, 10) }));
$("dataset").addEventListener("change", () => {
  const d = $("dataset").value;
  if (d && V.state && d !== V.state.dataset) send({ type: "set-dataset", dataset: d });
});
$("new-scene").addEventListener("click", async () => {
  try {
    const id = await createScene($("dataset").value || null);
    rememberScene(id);
    attach(id);
  } catch (e) {
    V.lastError = e.message;
  }
});

function reflectState(st) {
  $("mode").value = st.mode.mode;
  $("iso-label").hidden = st.mode.mode !== "isosurface";
  if (st.mode.mode === "isosurface" && document.activeElement !== $("iso")) $("iso").value = st.mode.value;
  $("shading").checked = st.shading;
  $("adaptive").checked = st.quality.adaptive;
  $("scale").value = st.quality.image_scale;
  $("spv").value = st.quality.samples_per_voxel;
  $("lens-on").checked = !!st.lens;
  $("slices-3d").checked = st.slices.show_in_3d;
  $("time-label").hidden = st.time_steps <= 1;
  $("time").max = Math.max(0, st.time_steps - 1);
  $("time").value = st.t;
  if ($("dataset").value !== st.dataset) $("dataset").value = st.dataset;
}

// ---------------------------------------------------------------- slice panels

const AXES = { x: 0, y: 1, z: 2 };
// For a panel fixing axis `a`: which volume axes run along the image's columns and rows, and
// whether rows run downwards (false: the row axis points up, as for z in coronal/sagittal).
const PANEL = {
  z: { u: 0, v: 1, down: true },
  y: { u: 0, v: 2, down: false },
  x: { u: 1, v: 2, down: false },
};
const sliceCache = { z: null, y: null, x: null }; // {key, img (canvas), w, h}
const sliceLoading = { z: null, y: null, x: null };
const sliceCanvases = { z: $("slice-z"), y: $("slice-y"), x: $("slice-x") };

/** The finest level whose largest slice has at most 256² voxels. */
function sliceLevel() {
  if (!info) return 0;
  for (let l = 0; l < info.levels.length; l++) {
    const d = info.levels[l].dims;
    if (Math.max(d.x * d.y, d.x * d.z, d.y * d.z) <= 256 * 256) return l;
  }
  return info.levels.length - 1;
}

const TYPED = {
  u8: Uint8Array, i8: Int8Array, u16: Uint16Array, i16: Int16Array,
  u32: Uint32Array, i32: Int32Array, f32: Float32Array, f64: Float64Array,
};

async function loadSlice(axis) {
  const st = V.state;
  if (!st || !info || info.name !== st.dataset) return;
  const level = sliceLevel();
  const L = info.levels[level].dims;
  const d0 = [info.dims.x, info.dims.y, info.dims.z];
  const dl = [L.x, L.y, L.z];
  const a = AXES[axis];
  const p0 = [st.slices.x, st.slices.y, st.slices.z][a];
  const pl = Math.min(dl[a] - 1, Math.floor((p0 * dl[a]) / d0[a]));
  const key = `${st.dataset}/${st.t}/${level}/${pl}`;
  if (sliceCache[axis]?.key === key || sliceLoading[axis] === key) return;
  sliceLoading[axis] = key;
  const min = [0, 0, 0];
  const max = dl.slice();
  min[a] = pl;
  max[a] = pl + 1;
  const region = `${min.join(",")}:${max.join(",")}`;
  try {
    const r = await api(`/api/datasets/${encodeURIComponent(st.dataset)}/region?level=${level}&t=${st.t}&region=${region}`);
    const dtype = r.headers.get("x-voltile-dtype") || info.voxel_type;
    const buf = await r.arrayBuffer();
    const T = TYPED[dtype];
    if (!T) throw new Error(`slice: unsupported voxel type ${dtype}`);
    const vals = new T(buf);
    const P = PANEL[axis];
    const w = dl[P.u];
    const h = dl[P.v];
    const [lo, hi] = st.tf && st.tf.domain ? st.tf.domain : info.value_range;
    const k = hi > lo ? 255 / (hi - lo) : 0;
    const img = new ImageData(w, h);
    // The region is dense z,y,x with extent 1 along `a`.
    const stride = [1, max[0] - min[0], (max[0] - min[0]) * (max[1] - min[1])];
    for (let j = 0; j < h; j++) {
      const vj = P.down ? j : h - 1 - j;
      for (let i = 0; i < w; i++) {
        const idx = i * stride[P.u] + vj * stride[P.v];
        const g = Math.max(0, Math.min(255, (vals[idx] - lo) * k));
        const o = (j * w + i) * 4;
        img.data[o] = img.data[o + 1] = img.data[o + 2] = g;
        img.data[o + 3] = 255;
      }
    }
    const off = document.createElement("canvas");
    off.width = w;
    off.height = h;
    off.getContext("2d").putImageData(img, 0, 0);
    if (sliceLoading[axis] === key) {
      sliceCache[axis] = { key, img: off, w, h };
      sliceLoading[axis] = null;
    }
    V.sliceLoads += 1;
    drawSlice(axis);
  } catch (e) {
    if (sliceLoading[axis] === key) sliceLoading[axis] = null;
    V.lastError = e.message;
  }
}

/** Where a panel draws its slice: the largest rectangle of the slice's physical aspect. */
function panelRect(axis) {
  const c = sliceCanvases[axis];
  const P = PANEL[axis];
  const d = [info.dims.x, info.dims.y, info.dims.z];
  const s = [info.spacing.x, info.spacing.y, info.spacing.z];
  const pw = d[P.u] * s[P.u];
  const ph = d[P.v] * s[P.v];
  const k = Math.min(c.width / pw, c.height / ph);
  const w = pw * k;
  const h = ph * k;
  return { x: (c.width - w) / 2, y: (c.height - h) / 2, w, h };
}

function drawSlice(axis) {
  const c = sliceCanvases[axis];
  const dpr = window.devicePixelRatio || 1;
  const W = Math.max(1, Math.round(c.clientWidth * dpr));
  const H = Math.max(1, Math.round(c.clientHeight * dpr));
  if (c.width !== W || c.height !== H) {
    c.width = W;
    c.height = H;
  }
  const g = c.getContext("2d");
  g.fillStyle = "#000";
  g.fillRect(0, 0, W, H);
  const st = V.state;
  if (!st || !info) return;
  const r = panelRect(axis);
  const cached = sliceCache[axis];
  if (cached) {
    g.imageSmoothingEnabled = false;
    g.drawImage(cached.img, r.x, r.y, r.w, r.h);
  }
  // Crosshair at the other two slice positions.
  const P = PANEL[axis];
  const d = [info.dims.x, info.dims.y, info.dims.z];
  const p = [st.slices.x, st.slices.y, st.slices.z];
  const cx = r.x + ((p[P.u] + 0.5) / d[P.u]) * r.w;
  const fv = (p[P.v] + 0.5) / d[P.v];
  const cy = r.y + (P.down ? fv : 1 - fv) * r.h;
  g.strokeStyle = "rgba(255, 200, 0, 0.85)";
  g.lineWidth = Math.max(1, dpr);
  g.beginPath();
  g.moveTo(cx, r.y);
  g.lineTo(cx, r.y + r.h);
  g.moveTo(r.x, cy);
  g.lineTo(r.x + r.w, cy);
  g.stroke();
  // The lens footprint.
  if (st.lens) {
    const l = st.lens;
    const x0 = r.x + (l.min[P.u] / d[P.u]) * r.w;
    const x1 = r.x + (l.max[P.u] / d[P.u]) * r.w;
    let y0 = l.min[P.v] / d[P.v];
    let y1 = l.max[P.v] / d[P.v];
    if (!P.down) [y0, y1] = [1 - y1, 1 - y0];
    g.strokeStyle = "rgba(80, 160, 255, 0.8)";
    g.strokeRect(x0, r.y + y0 * r.h, x1 - x0, (y1 - y0) * r.h);
  }
  $("pos-" + axis).textContent = `${["x", "y", "z"][AXES[axis]]} = ${p[AXES[axis]]}`;
}

function refreshSlices() {
  for (const axis of ["z", "y", "x"]) {
    loadSlice(axis);
    drawSlice(axis);
  }
}

let sliceDrag = null;
for (const axis of ["z", "y", "x"]) {
  const c = sliceCanvases[axis];
  const moveTo = (e) => {
    const st = V.state;
    if (!st || !info) return;
    const dpr = window.devicePixelRatio || 1;
    const b = c.getBoundingClientRect();
    const r = panelRect(axis);
    const fx = ((e.clientX - b.left) * dpr - r.x) / r.w;
    let fy = ((e.clientY - b.top) * dpr - r.y) / r.h;
    if (fx < 0 || fx > 1 || fy < 0 || fy > 1) return;
    const P = PANEL[axis];
    if (!P.down) fy = 1 - fy;
    const d = [info.dims.x, info.dims.y, info.dims.z];
    const p = [st.slices.x, st.slices.y, st.slices.z];
    p[P.u] = Math.min(d[P.u] - 1, Math.floor(fx * d[P.u]));
    p[P.v] = Math.min(d[P.v] - 1, Math.floor(fy * d[P.v]));
    send({ type: "set-slices", slices: { x: p[0], y: p[1], z: p[2], show_in_3d: st.slices.show_in_3d } });
  };
  c.addEventListener("pointerdown", (e) => {
    c.setPointerCapture(e.pointerId);
    sliceDrag = axis;
    moveTo(e);
  });
  c.addEventListener("pointermove", (e) => {
    if (sliceDrag === axis) moveTo(e);
  });
  c.addEventListener("pointerup", () => (sliceDrag = null));
  c.addEventListener(
    "wheel",
    (e) => {
      // Wheel steps through this panel's own slice.
      e.preventDefault();
      const st = V.state;
      if (!st || !info) return;
      const a = AXES[axis];
      const d = [info.dims.x, info.dims.y, info.dims.z];
      const p = [st.slices.x, st.slices.y, st.slices.z];
      p[a] = Math.max(0, Math.min(d[a] - 1, p[a] + (e.deltaY < 0 ? 1 : -1)));
      send({ type: "set-slices", slices: { x: p[0], y: p[1], z: p[2], show_in_3d: st.slices.show_in_3d } });
    },
    { passive: false },
  );
  new ResizeObserver(() => drawSlice(axis)).observe(c);
}

// ---------------------------------------------------------------- scene

async function onState(st) {
  const prev = V.state;
  V.state = st;
  reflectState(st);
  if (!info || info.name !== st.dataset) {
    try {
      info = await apiJson(`/api/datasets/${encodeURIComponent(st.dataset)}`);
    } catch (e) {
      V.lastError = e.message;
      return;
    }
    for (const k of ["z", "y", "x"]) sliceCache[k] = null;
  }
  if (!prev || prev.dataset !== st.dataset || prev.t !== st.t || JSON.stringify(prev.tf.domain) !== JSON.stringify(st.tf.domain)) {
    for (const k of ["z", "y", "x"]) sliceCache[k] = null;
  }
  refreshSlices();
}

function attach(id) {
  V.socket?.close();
  V.scene = id;
  V.frames = 0;
  V.lastHeader = null;
  $("scene-id").textContent = "scene " + id;
  const link = new URL(location.href);
  $("share").href = link.toString();
  const tfUrl = new URL("tf.html", location.href);
  tfUrl.search = location.search;
  $("open-tf").href = tfUrl.toString();
  V.socket = new SceneSocket(id, {
    onState,
    onFrame: drawFrame,
    onError: (m) => {
      V.lastError = m;
      updateStatus();
    },
    onClose: () => updateStatus(),
  });
  declareView();
}

async function main() {
  try {
    const list = await apiJson("/api/datasets");
    const sel = $("dataset");
    sel.innerHTML = "";
    for (const d of list) {
      const o = document.createElement("option");
      o.value = d.name;
      o.textContent = `${d.name} (${d.dims.x}×${d.dims.y}×${d.dims.z} ${d.voxel_type}${d.time_steps > 1 ? ", " + d.time_steps + " steps" : ""})`;
      sel.appendChild(o);
    }
    if (param("dataset")) sel.value = param("dataset");
    const id = await openScene();
    attach(id);
  } catch (e) {
    V.lastError = e.message;
    updateStatus();
  }
}

void withToken;
main();
