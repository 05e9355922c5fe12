// The Voltile viewer page: picks a dataset, creates or joins a scene (?scene=ID), shows the
// server-rendered 3D frames of the scene WebSocket, turns mouse / touch / keyboard input into
// scene events, and around the 3D view: three synchronized slice panels rendered by the server
// through the scene's transfer function (or gray window/level), a probe (hover / click) with
// "iso from probe", clip planes placed and oriented interactively (outlined over the 3D view),
// time playback that waits for each frame, a help overlay, and the roam latency (key press →
// refined frame drawn) measured here with performance.now().
// `window.voltile` exposes the live counters for scripts and the browser tests.

import { api, apiJson, openScene, createScene, rememberScene, SceneSocket, param } from "./common.js";

const $ = (id) => document.getElementById(id);
const canvas = $("canvas");
const ctx = canvas.getContext("2d");
const overlay = $("overlay");
const statusEl = $("status");
const roamEl = $("roam");

const V = (window.voltile = {
  scene: null,
  state: null,
  frames: 0,
  lastHeader: null,
  lastError: null,
  socket: null,
  // slices
  sliceLoads: 0,
  sliceRequests: 0,
  sliceMaxInFlight: 0,
  sliceInFlight: { x: 0, y: 0, z: 0 },
  // probe
  probe: null,
  probes: 0,
  // roam latency: {ms, first_ms, rev, first_timings, refined_timings} per measured key press
  roams: [],
  // time playback
  play: { on: false, steps: 0, log: [] },
  clip: null,
});

let info = null; // dataset info of the scene's dataset
const frameTimes = []; // arrival times of the last frames, for fps
let drawing = false; // a frame is being decoded
let queued = null; // the newest frame that arrived while decoding
const LENS_CAUSES = new Set(["move-lens", "resize-lens", "set-lens"]);

// ---------------------------------------------------------------- status line

function fmt(ms) {
  return ms >= 100 ? ms.toFixed(0) : ms.toFixed(1);
}

function median(a) {
  if (!a.length) return NaN;
  const s = [...a].sort((x, y) => x - y);
  const m = s.length >> 1;
  return s.length % 2 ? s[m] : (s[m - 1] + s[m]) / 2;
}

/** Fills `el` with `parts` (text, separator before it): each part stays on one line, and a
 * narrow window wraps the status line between parts. */
function setParts(el, parts) {
  el.replaceChildren(
    ...parts.flatMap(([sep, text]) => {
      const span = document.createElement("span");
      span.className = "part";
      span.textContent = text;
      return sep ? [sep, span] : [span];
    }),
  );
}

function updateStatus() {
  const h = V.lastHeader;
  const now = performance.now();
  while (frameTimes.length && now - frameTimes[0] > 2000) frameTimes.shift();
  const fps = frameTimes.length > 1 ? ((frameTimes.length - 1) * 1000) / (frameTimes[frameTimes.length - 1] - frameTimes[0]) : 0;
  const parts = [];
  if (h) {
    const t = h.timings;
    parts.push(
      ["", `frame ${h.seq} rev ${h.rev} ${h.width}×${h.height} ${h.format}${h.refined ? " refined" : ""}`],
      [" ", `scale ${h.image_scale.toFixed(2)} spv ${h.samples_per_voxel.toFixed(2)} level ${h.context_level}${h.lens_level != null ? "/" + h.lens_level : ""}`],
      [" | ", `read ${fmt(t.read_ms)} transfer ${fmt(t.transfer_ms)} hist ${fmt(t.histogram_ms)}`],
      [" ", `render ${fmt(t.render_ms)} encode ${fmt(t.encode_ms)}${t.wait_ms != null ? " wait " + fmt(t.wait_ms) : ""} ms`],
      [" | ", `${fps.toFixed(1)} fps`],
    );
  } else {
    parts.push(["", V.socket && V.socket.open ? "connected, waiting for the first frame…" : "connecting…"]);
  }
  if (V.lastError) parts.push(["  ", "⚠ " + V.lastError]);
  setParts(statusEl, parts);
  statusEl.classList.toggle("error", !!V.lastError && !h);
  const r = V.roams[V.roams.length - 1];
  if (r) {
    const ms = V.roams.slice(-20).map((x) => x.ms);
    setParts(roamEl, [
      [" | ", `roam ${fmt(r.ms)} ms (first ${fmt(r.first_ms)}),`],
      [" ", `median ${fmt(median(ms))} of ${ms.length}`],
    ]);
  }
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
      frameDrawn(header);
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

/** Book-keeping after a frame is on the canvas: roam latency, playback, deferred slices. */
function frameDrawn(h) {
  const now = performance.now();
  if (roam && roam.rev != null && h.rev >= roam.rev) {
    if (roam.first == null) {
      roam.first = now - roam.t0;
      roam.firstTimings = h.timings;
    }
    if (h.refined) {
      V.roams.push({ ms: now - roam.t0, first_ms: roam.first, rev: h.rev, first_timings: roam.firstTimings, refined_timings: h.timings, key: roam.key });
      roam = null;
    }
  }
  if (play.on && play.waitRev != null && h.rev >= play.waitRev) {
    V.play.log.push({ t: play.t, rev: play.waitRev, frame_rev: h.rev, ms: now - play.t0 });
    if (V.play.log.length > 200) V.play.log.shift();
    V.play.steps += 1;
    play.waitRev = null;
    clearTimeout(play.timer);
    play.timer = setTimeout(playStep, Math.max(0, 1000 / play.speed() - (now - play.t0)));
  }
  if (slicesDeferred && h.refined && V.socket && h.rev >= V.socket.rev) refreshSlices();
  drawOverlay();
}

// The view size declared to the server: the canvas's device pixels, at most ~2.3 Mpixel.
let viewSize = [0, 0];
function declareView() {
  const r = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  let w = Math.max(1, Math.round(r.width * dpr));
  let h = Math.max(1, Math.round(r.height * dpr));
  const max = 1920 * 1200;
  // ?view=WxH fixes the rendered size (benchmarks); the canvas shows it scaled to its box.
  const forced = /^(\d+)x(\d+)$/.exec(param("view") || "");
  if (forced) {
    w = Math.max(1, parseInt(forced[1], 10));
    h = Math.max(1, parseInt(forced[2], 10));
  } else if (w * h > max) {
    const k = Math.sqrt(max / (w * h));
    w = Math.round(w * k);
    h = Math.round(h * k);
  }
  viewSize = [w, h];
  V.viewSize = viewSize;
  V.socket?.setView(w, h);
  drawOverlay();
}
new ResizeObserver(declareView).observe(canvas);

// ---------------------------------------------------------------- sending events (coalesced)

let pending = { rotate: null, pan: null, zoom: 1, clip: false, cutFace: null };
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
  if (pending.clip) {
    pending.clip = false;
    const planes = clipGeometry();
    lastClipSent = JSON.stringify(planes);
    const ev = { type: "set-clip-planes", planes };
    if (pending.cutFace != null) {
      ev.cut_face_opacity = pending.cutFace;
      pending.cutFace = null;
    }
    s.send(ev);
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
let dragMode = null; // "rotate" | "pan" | "pinch"
let last = null;
let pinch = null; // {dist, cx, cy}
let downAt = null; // where the pointer went down (a click probes)

canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("pointerdown", (e) => {
  canvas.focus();
  canvas.setPointerCapture(e.pointerId);
  pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
  if (pointers.size === 1) {
    dragMode = e.button === 2 || e.button === 1 || e.shiftKey ? "pan" : "rotate";
    last = e;
    downAt = { x: e.clientX, y: e.clientY, moved: false };
  } else if (pointers.size === 2) {
    dragMode = "pinch";
    pinch = pinchGeom();
    downAt = null;
  }
  canvas.style.cursor = "grabbing";
});

function pinchGeom() {
  const [a, b] = [...pointers.values()];
  return { dist: Math.hypot(a.x - b.x, a.y - b.y), cx: (a.x + b.x) / 2, cy: (a.y + b.y) / 2 };
}

canvas.addEventListener("pointermove", (e) => {
  if (!pointers.has(e.pointerId)) {
    // Hovering: probe what is under the pointer (unless a click pinned a probe).
    if (e.pointerType === "mouse" && !probePinned) probePixel(e);
    return;
  }
  pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
  if (downAt && Math.hypot(e.clientX - downAt.x, e.clientY - downAt.y) > 4) downAt.moved = true;
  const r = canvas.getBoundingClientRect();
  if (dragMode === "pinch" && pointers.size >= 2) {
    const g = pinchGeom();
    if (pinch.dist > 0 && g.dist > 0) pending.zoom *= g.dist / pinch.dist;
    addPan((g.cx - pinch.cx) / r.width, -(g.cy - pinch.cy) / r.height);
    pinch = g;
    schedule();
    return;
  }
  if (!last || (downAt && !downAt.moved)) return;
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
    if (e.type === "pointerup" && downAt && !downAt.moved && e.button === 0) {
      // A click (or a tap) pins a probe there.
      probePinned = true;
      probePixel(e);
    }
    dragMode = null;
    last = null;
    pinch = null;
    downAt = null;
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

// Roam latency: the last lens key press, until the refined frame of its revision is drawn.
let roam = null; // {t0, seq, rev, first, firstTimings, key}
let lensSent = 0; // lens events sent by this page
let lensAcked = 0; // of those, the ones whose new state came back

function lensEvent(ev, key) {
  lensSent += 1;
  roam = { t0: performance.now(), seq: lensSent, rev: null, first: null, firstTimings: null, key };
  send(ev);
}

function typing(e) {
  const t = e.target;
  if (!t || !t.tagName) return false;
  if (t.tagName === "TEXTAREA" || t.tagName === "SELECT") return true;
  return t.tagName === "INPUT" && !["checkbox", "button"].includes(t.type);
}

document.addEventListener("keydown", (e) => {
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  const inView = e.target === canvas || e.target === document.body;
  if (e.key === "Escape") {
    $("help").hidden = true;
    probePinned = false;
    return;
  }
  if (typing(e)) return;
  const step = lensStep();
  let handled = true;
  if (inView && e.shiftKey && e.key.startsWith("Arrow")) {
    const d = { ArrowLeft: [-5, 0], ArrowRight: [5, 0], ArrowUp: [0, 5], ArrowDown: [0, -5] }[e.key];
    send({ type: "orbit", dx_degrees: d[0], dy_degrees: d[1] });
  } else if (inView && e.key === "ArrowLeft") lensEvent({ type: "move-lens", delta: [-step[0], 0, 0] }, e.key);
  else if (inView && e.key === "ArrowRight") lensEvent({ type: "move-lens", delta: [step[0], 0, 0] }, e.key);
  else if (inView && e.key === "ArrowUp") lensEvent({ type: "move-lens", delta: [0, step[1], 0] }, e.key);
  else if (inView && e.key === "ArrowDown") lensEvent({ type: "move-lens", delta: [0, -step[1], 0] }, e.key);
  else if (inView && e.key === "PageUp") lensEvent({ type: "move-lens", delta: [0, 0, step[2]] }, e.key);
  else if (inView && e.key === "PageDown") lensEvent({ type: "move-lens", delta: [0, 0, -step[2]] }, e.key);
  else if (inView && (e.key === "+" || e.key === "=")) lensEvent({ type: "resize-lens", factor: 1.25 }, e.key);
  else if (inView && (e.key === "-" || e.key === "_")) lensEvent({ type: "resize-lens", factor: 0.8 }, e.key);
  else if (inView && e.key === "z") send({ type: "zoom", factor: 1.2 });
  else if (inView && e.key === "Z") send({ type: "zoom", factor: 1 / 1.2 });
  else if (e.key === "?" || e.key === "h") $("help").hidden = !$("help").hidden;
  else if (e.key === "c" || e.key === "C") toggleClipPanel();
  else if (e.key === "l" || e.key === "L") $("lens-on").click();
  else if (e.key === "s" || e.key === "S") $("slices-3d").click();
  else if (e.key === "i" || e.key === "I") isoFromProbe();
  else if (e.key === "m" || e.key === "M") {
    const opts = ["composite", "mip", "isosurface"];
    $("mode").value = opts[(opts.indexOf($("mode").value) + 1) % opts.length];
    send({ type: "set-mode", mode: modeFromControls() });
  } else if (e.key === " " && V.state && V.state.time_steps > 1) togglePlay();
  else if (e.key === "]" && V.state) stepTime(1);
  else if (e.key === "[" && V.state) stepTime(-1);
  else handled = false;
  if (handled) e.preventDefault();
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
$("help-button").addEventListener("click", () => ($("help").hidden = !$("help").hidden));
$("help-close").addEventListener("click", () => ($("help").hidden = true));
$("help").addEventListener("click", (e) => {
  if (e.target === $("help")) $("help").hidden = true;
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
  $("time-bar").hidden = st.time_steps <= 1;
  $("time").max = Math.max(0, st.time_steps - 1);
  if (document.activeElement !== $("time") || !timeDragging) $("time").value = st.t;
  $("time-counter").textContent = `t ${st.t} / ${st.time_steps - 1}`;
  if ($("dataset").value !== st.dataset) $("dataset").value = st.dataset;
}

// ---------------------------------------------------------------- probe

let probePinned = false;
let probeBusy = false;
let probeWanted = null; // the newest probe query waiting for the one in flight
let probeMarker = null; // [fx, fy] of the last 3D probe, for the overlay

/** Probes the 3D view at a pointer position (one request in flight, the newest one waiting). */
function probePixel(e) {
  if (!V.scene || !viewSize[0]) return;
  const r = canvas.getBoundingClientRect();
  const fx = (e.clientX - r.left) / r.width;
  const fy = (e.clientY - r.top) / r.height;
  if (fx < 0 || fy < 0 || fx > 1 || fy > 1) return;
  const x = fx * viewSize[0];
  const y = fy * viewSize[1];
  requestProbe(`x=${x.toFixed(1)}&y=${y.toFixed(1)}&width=${viewSize[0]}&height=${viewSize[1]}`, [fx, fy]);
}

function requestProbe(query, marker) {
  probeWanted = { query, marker };
  if (!probeBusy) runProbes();
}

async function runProbes() {
  probeBusy = true;
  try {
    while (probeWanted) {
      const q = probeWanted;
      probeWanted = null;
      try {
        const j = await apiJson(`/api/scenes/${encodeURIComponent(V.scene)}/probe?${q.query}`);
        V.probe = j;
        V.probes += 1;
        probeMarker = j.hit ? q.marker : null;
        showProbe(j);
      } catch (e) {
        V.lastError = e.message;
      }
    }
  } finally {
    probeBusy = false;
  }
}

function num(v) {
  if (!Number.isFinite(v)) return String(v);
  const a = Math.abs(v);
  return a !== 0 && (a >= 1e5 || a < 1e-3) ? v.toExponential(3) : +v.toPrecision(5) + "";
}

function showProbe(j) {
  $("probe-box").hidden = false;
  const pin = probePinned ? "pinned · " : "";
  if (!j.hit) {
    $("probe-text").textContent = pin + "probe: nothing under the pointer";
    $("iso-from-probe").disabled = true;
  } else {
    const where = j.source === "voxel" ? "slice" : `${j.source}, level ${j.level}`;
    $("probe-text").innerHTML = "";
    const lines = [
      `${pin}voxel (${j.voxel.join(", ")})`,
      `position (${j.world.map(num).join(", ")})`,
      `value ${num(j.value)}  [${where}]`,
    ];
    for (const l of lines) {
      const d = document.createElement("div");
      d.textContent = l;
      $("probe-text").appendChild(d);
    }
    $("iso-from-probe").disabled = false;
  }
  drawOverlay();
}

function isoFromProbe() {
  const p = V.probe;
  if (!p || !p.hit || !Number.isFinite(p.value)) return;
  $("iso").value = p.value;
  $("mode").value = "isosurface";
  send({ type: "set-mode", mode: { mode: "isosurface", value: p.value } });
}
$("iso-from-probe").addEventListener("click", isoFromProbe);

// ---------------------------------------------------------------- slice panels

const AXES = { x: 0, y: 1, z: 2 };
// For a panel fixing axis `a`: which volume axes run along the image's columns and rows, and
// whether rows run downwards (false: the row axis points up, as for z in coronal/sagittal).
const PANEL = {
  z: { u: 0, v: 1, down: true },
  y: { u: 0, v: 2, down: false },
  x: { u: 1, v: 2, down: false },
};
const sliceCanvases = { z: $("slice-z"), y: $("slice-y"), x: $("slice-x") };
// Per panel: the image shown (bitmap + its key), the request in flight and the newest wanted.
const SL = {};
for (const a of ["z", "y", "x"]) SL[a] = { img: null, have: null, busy: false, inflight: null, want: null };
let slicesDeferred = false;
// The slice point as this page last set it (ahead of the scene while its events travel), so
// that fast wheel steps add up.
let slicePos = null;
function curSlices() {
  const st = V.state;
  return slicePos ? slicePos.slice() : [st.slices.x, st.slices.y, st.slices.z];
}
function sendSlices(p) {
  slicePos = p.slice();
  send({ type: "set-slices", slices: { x: p[0], y: p[1], z: p[2], show_in_3d: V.state.slices.show_in_3d } });
}
let sliceFallback = null;

function sliceColorQuery() {
  if ($("slice-color").value !== "gray") return "color=tf";
  const w = parseFloat($("wl-window").value);
  const c = parseFloat($("wl-center").value);
  let q = "color=gray";
  if (Number.isFinite(w) && w > 0) q += `&window=${w}`;
  if (Number.isFinite(c)) q += `&center=${c}`;
  return q;
}

/** What a panel should show now: a key (the image changes when it changes) and the query. */
function sliceWanted(axis) {
  const st = V.state;
  if (!st || !info || info.name !== st.dataset) return null;
  const r = panelRect(axis);
  const w = Math.max(1, Math.min(1024, Math.round(r.w)));
  const h = Math.max(1, Math.min(1024, Math.round(r.h)));
  const index = st.slices[axis];
  const color = sliceColorQuery();
  const tfPart = color === "color=tf" ? st.tf : null;
  const key = JSON.stringify([st.dataset, st.t, index, color, tfPart, st.lens, st.context_level, st.lens_level, w, h]);
  return { key, query: `axis=${axis}&index=${index}&${color}&width=${w}&height=${h}` };
}

function loadSlice(axis) {
  const k = sliceWanted(axis);
  const s = SL[axis];
  if (!k || s.have === k.key || s.inflight === k.key) return;
  s.want = k; // replaces any older wanted one: stale requests are never sent
  if (!s.busy) fetchSlices(axis);
}

async function fetchSlices(axis) {
  const s = SL[axis];
  s.busy = true;
  try {
    while (s.want) {
      const k = s.want;
      s.want = null;
      if (k.key === s.have) continue;
      s.inflight = k.key;
      V.sliceInFlight[axis] += 1;
      V.sliceMaxInFlight = Math.max(V.sliceMaxInFlight, V.sliceInFlight[axis]);
      V.sliceRequests += 1;
      try {
        const r = await api(`/api/scenes/${encodeURIComponent(V.scene)}/slice?${k.query}`);
        const bmp = await createImageBitmap(await r.blob());
        s.img?.close?.();
        s.img = bmp;
        s.have = k.key;
        s.rev = parseInt(r.headers.get("x-voltile-rev") || "0", 10);
        s.level = r.headers.get("x-voltile-level");
        s.lensLevel = r.headers.get("x-voltile-lens-level");
        V.sliceLoads += 1;
        drawSlice(axis);
      } catch (e) {
        V.lastError = e.message;
      } finally {
        V.sliceInFlight[axis] -= 1;
        s.inflight = null;
      }
    }
  } finally {
    s.busy = false;
  }
}

/** Where a panel draws its slice: the largest rectangle of the slice's physical aspect. */
function panelRect(axis) {
  const c = sliceCanvases[axis];
  fitCanvas(c);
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

function fitCanvas(c) {
  const dpr = window.devicePixelRatio || 1;
  const W = Math.max(1, Math.round(c.clientWidth * dpr));
  const H = Math.max(1, Math.round(c.clientHeight * dpr));
  if (c.width !== W || c.height !== H) {
    c.width = W;
    c.height = H;
  }
  return [W, H, dpr];
}

function drawSlice(axis) {
  const c = sliceCanvases[axis];
  const [W, H, dpr] = fitCanvas(c);
  const g = c.getContext("2d");
  g.fillStyle = "#000";
  g.fillRect(0, 0, W, H);
  const st = V.state;
  if (!st || !info) return;
  const r = panelRect(axis);
  const s = SL[axis];
  if (s.img) {
    g.imageSmoothingEnabled = false;
    g.drawImage(s.img, r.x, r.y, r.w, r.h);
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
  const lv = s.level != null ? ` · L${s.level}${s.lensLevel != null ? "/" + s.lensLevel : ""}` : "";
  $("pos-" + axis).textContent = `${["x", "y", "z"][AXES[axis]]} = ${p[AXES[axis]]}${lv}`;
  $("pos-" + axis).title = "slice index (level-0 voxels) · resolution level shown (context/lens)";
}

/** Reloads what changed. While the 3D view is behind the scene, waits for its refined frame
 * (or 400 ms) so that slices never compete with a roam. */
function refreshSlices() {
  for (const axis of ["z", "y", "x"]) drawSlice(axis);
  const behind = V.socket && V.lastHeader && (V.lastHeader.rev < V.socket.rev || !V.lastHeader.refined) && viewSize[0] > 0;
  if (behind && V.sliceLoads >= 3) {
    // The first deferral starts the clock: continuous changes (playback, drags) still update
    // the panels at least every 400 ms.
    if (!slicesDeferred) {
      slicesDeferred = true;
      clearTimeout(sliceFallback);
      sliceFallback = setTimeout(() => {
        if (slicesDeferred) refreshSlicesNow();
      }, 400);
    }
    return;
  }
  refreshSlicesNow();
}

function refreshSlicesNow() {
  slicesDeferred = false;
  clearTimeout(sliceFallback);
  for (const axis of ["z", "y", "x"]) loadSlice(axis);
}

$("slice-color").addEventListener("change", () => {
  $("wl").hidden = $("slice-color").value !== "gray";
  if ($("slice-color").value === "gray" && V.state && !$("wl-window").value) {
    const [lo, hi] = V.state.tf.domain;
    $("wl-window").value = +(hi - lo).toPrecision(6);
    $("wl-center").value = +((lo + hi) / 2).toPrecision(6);
  }
  refreshSlicesNow();
});
for (const id of ["wl-window", "wl-center"]) $(id).addEventListener("change", refreshSlicesNow);

/** The level-0 voxel under a pointer in a slice panel, or null off the slice. */
function panelVoxel(axis, e) {
  const st = V.state;
  if (!st || !info) return null;
  const c = sliceCanvases[axis];
  const dpr = window.devicePixelRatio || 1;
  const b = c.getBoundingClientRect();
  const r = panelRect(axis);
  const fx = ((e.clientX - b.left) * dpr - r.x) / r.w;
  let fy = ((e.clientY - b.top) * dpr - r.y) / r.h;
  if (fx < 0 || fx > 1 || fy < 0 || fy > 1) return null;
  const P = PANEL[axis];
  if (!P.down) fy = 1 - fy;
  const d = [info.dims.x, info.dims.y, info.dims.z];
  const p = curSlices();
  p[P.u] = Math.min(d[P.u] - 1, Math.floor(fx * d[P.u]));
  p[P.v] = Math.min(d[P.v] - 1, Math.floor(fy * d[P.v]));
  return p;
}

let sliceDrag = null;
for (const axis of ["z", "y", "x"]) {
  const c = sliceCanvases[axis];
  const moveTo = (e) => {
    const p = panelVoxel(axis, e);
    if (!p) return;
    sendSlices(p);
    requestProbe(`voxel=${p.join(",")}`, null);
  };
  c.addEventListener("pointerdown", (e) => {
    c.setPointerCapture(e.pointerId);
    sliceDrag = axis;
    moveTo(e);
  });
  c.addEventListener("pointermove", (e) => {
    if (sliceDrag === axis) moveTo(e);
    else if (e.pointerType === "mouse" && !probePinned) {
      const p = panelVoxel(axis, e);
      if (p) requestProbe(`voxel=${p.join(",")}`, null);
    }
  });
  c.addEventListener("pointerup", () => (sliceDrag = null));
  c.addEventListener("pointercancel", () => (sliceDrag = null));
  c.addEventListener(
    "wheel",
    (e) => {
      // Wheel steps through this panel's own slice.
      e.preventDefault();
      const st = V.state;
      if (!st || !info) return;
      const a = AXES[axis];
      const d = [info.dims.x, info.dims.y, info.dims.z];
      const p = curSlices();
      p[a] = Math.max(0, Math.min(d[a] - 1, p[a] + (e.deltaY < 0 ? 1 : -1)));
      sendSlices(p);
    },
    { passive: false },
  );
  new ResizeObserver(() => {
    drawSlice(axis);
    loadSlice(axis);
  }).observe(c);
}

// ---------------------------------------------------------------- clip planes

// The local model: up to 6 planes, each {on, az, el, offset} (degrees; offset in half volume
// diagonals from the centre along the normal). The scene holds the enabled ones as
// point + normal; a change from elsewhere rebuilds the model from the scene.
const MAX_PLANES = 6;
const clip = (V.clip = { planes: [], sel: -1 });
let lastClipSent = "[]";

function volumeBox() {
  const st = V.state;
  const d = [st.dims.x, st.dims.y, st.dims.z];
  const s = [st.spacing.x, st.spacing.y, st.spacing.z];
  const size = d.map((n, a) => n * s[a]);
  const centre = size.map((v) => v / 2);
  const half = 0.5 * Math.hypot(...size);
  return { size, centre, half };
}

function normalOf(pl) {
  const az = (pl.az * Math.PI) / 180;
  const el = (pl.el * Math.PI) / 180;
  return [Math.cos(el) * Math.cos(az), Math.cos(el) * Math.sin(az), Math.sin(el)];
}

function planeGeom(pl) {
  const { centre, half } = volumeBox();
  const n = normalOf(pl);
  return { point: centre.map((c, a) => c + pl.offset * half * n[a]), normal: n };
}

function clipGeometry() {
  return clip.planes.filter((p) => p.on).map(planeGeom);
}

function fromGeom(g) {
  const { centre, half } = volumeBox();
  const l = Math.hypot(...g.normal) || 1;
  const n = g.normal.map((v) => v / l);
  const off = (n[0] * (g.point[0] - centre[0]) + n[1] * (g.point[1] - centre[1]) + n[2] * (g.point[2] - centre[2])) / half;
  return {
    on: true,
    az: (Math.atan2(n[1], n[0]) * 180) / Math.PI,
    el: (Math.asin(Math.max(-1, Math.min(1, n[2]))) * 180) / Math.PI,
    offset: Math.max(-1, Math.min(1, off)),
  };
}

function syncClipFromState(st) {
  const j = JSON.stringify(st.clip_planes);
  if (j === lastClipSent) return;
  lastClipSent = j;
  const off = clip.planes.filter((p) => !p.on);
  clip.planes = st.clip_planes.map(fromGeom).concat(off).slice(0, MAX_PLANES);
  if (clip.sel >= clip.planes.length) clip.sel = clip.planes.length - 1;
  if (clip.sel < 0 && clip.planes.length) clip.sel = 0;
  reflectClip();
}

function clipChanged() {
  pending.clip = true;
  schedule();
  reflectClip();
  drawOverlay();
}

function reflectClip() {
  const sel = $("clip-select");
  sel.innerHTML = "";
  clip.planes.forEach((p, i) => {
    const o = document.createElement("option");
    o.value = i;
    o.textContent = `${i + 1}${p.on ? "" : " (off)"}`;
    sel.appendChild(o);
  });
  sel.value = clip.sel;
  const pl = clip.planes[clip.sel];
  $("clip-controls").hidden = !pl;
  $("clip-remove").disabled = !pl;
  $("clip-add").disabled = clip.planes.length >= MAX_PLANES;
  $("clip-button").textContent = clip.planes.some((p) => p.on) ? `Clip planes (${clip.planes.filter((p) => p.on).length})` : "Clip planes";
  if (!pl) return;
  $("clip-on").checked = pl.on;
  $("clip-offset").value = pl.offset;
  $("clip-az").value = pl.az;
  $("clip-el").value = pl.el;
  $("clip-offset-out").textContent = pl.offset.toFixed(2);
  $("clip-az-out").textContent = `${Math.round(pl.az)}°`;
  $("clip-el-out").textContent = `${Math.round(pl.el)}°`;
  drawSphere();
}

function toggleClipPanel(show) {
  const p = $("clip-panel");
  p.hidden = show === undefined ? !p.hidden : !show;
  $("clip-button").setAttribute("aria-pressed", String(!p.hidden));
  if (!p.hidden && !clip.planes.length && V.state) addPlane();
  reflectClip();
  drawOverlay();
}
$("clip-button").addEventListener("click", () => toggleClipPanel());
$("clip-close").addEventListener("click", () => toggleClipPanel(false));

function addPlane() {
  if (clip.planes.length >= MAX_PLANES || !V.state) return;
  // A new plane faces the camera, through the centre.
  const pl = { on: true, az: 0, el: 0, offset: 0 };
  const b = basis(V.state.camera);
  if (b) Object.assign(pl, fromGeom({ point: volumeBox().centre, normal: b.forward.map((v) => -v) }), { offset: 0 });
  clip.planes.push(pl);
  clip.sel = clip.planes.length - 1;
  clipChanged();
}
$("clip-add").addEventListener("click", addPlane);
$("clip-remove").addEventListener("click", () => {
  if (clip.sel < 0) return;
  clip.planes.splice(clip.sel, 1);
  clip.sel = Math.min(clip.sel, clip.planes.length - 1);
  clipChanged();
});
$("clip-select").addEventListener("change", () => {
  clip.sel = parseInt($("clip-select").value, 10);
  reflectClip();
  drawOverlay();
});
const selPlane = () => clip.planes[clip.sel];
$("clip-on").addEventListener("change", () => {
  if (!selPlane()) return;
  selPlane().on = $("clip-on").checked;
  clipChanged();
});
for (const [id, k] of [["clip-offset", "offset"], ["clip-az", "az"], ["clip-el", "el"]]) {
  $(id).addEventListener("input", () => {
    if (!selPlane()) return;
    selPlane()[k] = parseFloat($(id).value);
    clipChanged();
  });
}
$("clip-flip").addEventListener("click", () => {
  const p = selPlane();
  if (!p) return;
  p.az = p.az > 0 ? p.az - 180 : p.az + 180;
  p.el = -p.el;
  p.offset = -p.offset;
  clipChanged();
});
for (const [id, az, el] of [["clip-x", 0, 0], ["clip-y", 90, 0], ["clip-z", 0, 90]]) {
  $(id).addEventListener("click", () => {
    const p = selPlane();
    if (!p) return;
    p.az = az;
    p.el = el;
    clipChanged();
  });
}
$("clip-view").addEventListener("click", () => {
  const p = selPlane();
  const b = V.state && basis(V.state.camera);
  if (!p || !b) return;
  const g = fromGeom({ point: volumeBox().centre, normal: b.forward.map((v) => -v) });
  p.az = g.az;
  p.el = g.el;
  clipChanged();
});
// "cut face shows data": a scene setting (`cut_face_opacity` of the clip-plane event, 0 = off):
// the ray caster draws each cut face with the data's transfer-function colour, so it is hidden
// correctly wherever the remaining volume lies in front of it.
$("clip-cutface").addEventListener("change", () => {
  pending.cutFace = $("clip-cutface").checked ? 1 : 0;
  pending.clip = true;
  schedule();
});

// The orientation sphere: the normal seen from the camera; drag to point it.
const sphere = $("clip-sphere");
function drawSphere() {
  const g = sphere.getContext("2d");
  const W = sphere.width;
  const R = W / 2 - 4;
  g.clearRect(0, 0, W, W);
  const grad = g.createRadialGradient(W / 2 - R / 3, W / 2 - R / 3, R / 8, W / 2, W / 2, R);
  grad.addColorStop(0, "#7d8a99");
  grad.addColorStop(1, "#2a3038");
  g.fillStyle = grad;
  g.beginPath();
  g.arc(W / 2, W / 2, R, 0, 2 * Math.PI);
  g.fill();
  const p = selPlane();
  const b = V.state && basis(V.state.camera);
  if (!p || !b) return;
  const n = normalOf(p);
  const u = dot(n, b.right);
  const v = dot(n, b.up);
  const toward = -dot(n, b.forward) >= 0;
  const x = W / 2 + u * R;
  const y = W / 2 - v * R;
  g.strokeStyle = "#ffcc33";
  g.lineWidth = 2;
  g.beginPath();
  g.moveTo(W / 2, W / 2);
  g.lineTo(x, y);
  g.stroke();
  g.beginPath();
  g.arc(x, y, 5, 0, 2 * Math.PI);
  if (toward) {
    g.fillStyle = "#ffcc33";
    g.fill();
  } else g.stroke();
}
let sphereDrag = false;
function sphereAt(e) {
  const p = selPlane();
  const b = V.state && basis(V.state.camera);
  if (!p || !b) return;
  const r = sphere.getBoundingClientRect();
  const R = r.width / 2 - 4;
  let u = (e.clientX - r.left - r.width / 2) / R;
  let v = -(e.clientY - r.top - r.height / 2) / R;
  const l = Math.hypot(u, v);
  if (l > 1) {
    u /= l;
    v /= l;
  }
  const w = Math.sqrt(Math.max(0, 1 - u * u - v * v));
  const n = [0, 1, 2].map((a) => u * b.right[a] + v * b.up[a] - w * b.forward[a]);
  const g = fromGeom({ point: volumeBox().centre, normal: n });
  p.az = g.az;
  p.el = g.el;
  clipChanged();
}
sphere.addEventListener("pointerdown", (e) => {
  sphere.setPointerCapture(e.pointerId);
  sphereDrag = true;
  sphereAt(e);
});
sphere.addEventListener("pointermove", (e) => sphereDrag && sphereAt(e));
sphere.addEventListener("pointerup", () => (sphereDrag = false));
sphere.addEventListener("pointercancel", () => (sphereDrag = false));

// ---------------------------------------------------------------- overlay (clip outlines, probe)

const sub3 = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => {
  const l = Math.hypot(...a);
  return l > 0 ? a.map((v) => v / l) : null;
};

/** The camera frame, as voltile-core builds it. */
function basis(cam) {
  const forward = norm(sub3(cam.target, cam.eye));
  if (!forward) return null;
  const right = norm(cross(forward, cam.up));
  if (!right) return null;
  return { forward, right, up: cross(right, forward) };
}

/** Projects a world point to fractions of the view (x from the left, y from the top). */
function project(cam, b, aspect, p) {
  const d = sub3(p, cam.eye);
  const depth = dot(d, b.forward);
  const x = dot(d, b.right);
  const y = dot(d, b.up);
  const proj = cam.projection || { kind: "perspective", fovy_degrees: 45 };
  if (proj.kind === "orthographic") {
    const hh = proj.height / 2;
    return [0.5 + x / (2 * hh * aspect), 0.5 - y / (2 * hh)];
  }
  if (depth <= (cam.near || 0.01)) return null;
  const t = Math.tan(((proj.fovy_degrees || 45) * Math.PI) / 360);
  return [0.5 + x / depth / (2 * t * aspect), 0.5 - y / depth / (2 * t)];
}

/** The polygon where a plane cuts the volume box (world points, in order), or []. */
function planePolygon(g, size) {
  const pts = [];
  const corner = (i) => [i & 1 ? size[0] : 0, i & 2 ? size[1] : 0, i & 4 ? size[2] : 0];
  const f = (p) => dot(sub3(p, g.point), g.normal);
  for (let i = 0; i < 8; i++)
    for (const bit of [1, 2, 4]) {
      if (i & bit) continue;
      const a = corner(i);
      const b = corner(i | bit);
      const fa = f(a);
      const fb = f(b);
      if ((fa < 0) !== (fb < 0) && fa !== fb) {
        const t = fa / (fa - fb);
        pts.push([0, 1, 2].map((k) => a[k] + (b[k] - a[k]) * t));
      }
    }
  if (pts.length < 3) return [];
  const c = [0, 1, 2].map((k) => pts.reduce((s, p) => s + p[k], 0) / pts.length);
  const n = norm(g.normal);
  const e1 = norm(sub3(pts[0], c)) || [1, 0, 0];
  const e2 = cross(n, e1);
  return pts
    .map((p) => ({ p, a: Math.atan2(dot(sub3(p, c), e2), dot(sub3(p, c), e1)) }))
    .sort((x, y) => x.a - y.a)
    .map((x) => x.p);
}

function drawOverlay() {
  const [W, H, dpr] = fitCanvas(overlay);
  const g = overlay.getContext("2d");
  g.clearRect(0, 0, W, H);
  const st = V.state;
  if (!st) return;
  const b = basis(st.camera);
  if (!b) return;
  const aspect = W / Math.max(1, H);
  const { size } = volumeBox();
  clip.planes.forEach((pl, i) => {
    if (!pl.on && i !== clip.sel) return;
    const poly = planePolygon(planeGeom(pl), size);
    if (!poly.length) return;
    const pts = poly.map((p) => project(st.camera, b, aspect, p));
    if (pts.some((p) => !p)) return;
    g.beginPath();
    pts.forEach(([x, y], k) => (k ? g.lineTo(x * W, y * H) : g.moveTo(x * W, y * H)));
    g.closePath();
    const selected = i === clip.sel && !$("clip-panel").hidden;
    g.fillStyle = selected ? "rgba(255, 204, 51, 0.10)" : "rgba(120, 200, 255, 0.06)";
    g.fill();
    g.setLineDash(pl.on ? [] : [6 * dpr, 4 * dpr]);
    g.lineWidth = (selected ? 2 : 1.25) * dpr;
    g.strokeStyle = selected ? "rgba(255, 204, 51, 0.95)" : "rgba(120, 200, 255, 0.8)";
    g.stroke();
    g.setLineDash([]);
  });
  if (probeMarker && V.probe && V.probe.hit) {
    const [fx, fy] = probeMarker;
    g.strokeStyle = probePinned ? "#ff5c8a" : "rgba(255,255,255,0.9)";
    g.lineWidth = 1.5 * dpr;
    g.beginPath();
    g.arc(fx * W, fy * H, 6 * dpr, 0, 2 * Math.PI);
    g.moveTo(fx * W - 10 * dpr, fy * H);
    g.lineTo(fx * W - 3 * dpr, fy * H);
    g.moveTo(fx * W + 3 * dpr, fy * H);
    g.lineTo(fx * W + 10 * dpr, fy * H);
    g.stroke();
  }
}
new ResizeObserver(drawOverlay).observe(overlay);

// ---------------------------------------------------------------- time playback

// Playback sends one set-time at a time and waits for a frame of its revision before the next
// step (never queues): at most one step is ever outstanding.
let timeSent = 0; // set-time events sent by this page
let timeAcked = 0;
let timeDragging = false;
const play = {
  on: false,
  t: 0,
  t0: 0,
  seq: 0,
  waitRev: null,
  timer: null,
  speed: () => parseFloat($("speed").value) || 5,
};

function sendTime(t) {
  timeSent += 1;
  play.seq = timeSent;
  play.t = t;
  play.t0 = performance.now();
  play.waitRev = null;
  send({ type: "set-time", t });
}

function playStep() {
  const st = V.state;
  if (!play.on || !st) return;
  let t = st.t + 1;
  if (t >= st.time_steps) {
    if (!$("loop").checked) {
      togglePlay(false);
      return;
    }
    t = 0;
  }
  sendTime(t);
  // Should the frame never come (an error), go on after a while rather than stall.
  clearTimeout(play.timer);
  play.timer = setTimeout(() => {
    if (play.on && play.waitRev !== undefined) {
      play.waitRev = null;
      playStep();
    }
  }, 10000);
}

function togglePlay(on) {
  play.on = on === undefined ? !play.on : on;
  V.play.on = play.on;
  $("play").textContent = play.on ? "⏸" : "▶";
  $("play").setAttribute("aria-label", play.on ? "pause" : "play");
  clearTimeout(play.timer);
  if (play.on) playStep();
}

function stepTime(d) {
  const st = V.state;
  if (!st || st.time_steps <= 1) return;
  togglePlay(false);
  const t = Math.max(0, Math.min(st.time_steps - 1, st.t + d));
  if (t !== st.t) sendTime(t);
}

$("play").addEventListener("click", () => togglePlay());
$("time").addEventListener("pointerdown", () => (timeDragging = true));
$("time").addEventListener("pointerup", () => (timeDragging = false));
$("time").addEventListener("input", () => {
  togglePlay(false);
  const t = parseInt($("time").value, 10);
  $("time-counter").textContent = `t ${t} / ${V.state ? V.state.time_steps - 1 : 0}`;
  if (V.state && t !== V.state.t) sendTime(t);
});

// ---------------------------------------------------------------- scene

async function onState(st, msg) {
  const prev = V.state;
  V.state = st;
  const mine = msg && msg.type === "state" && V.socket && msg.from === V.socket.client;
  if (mine && LENS_CAUSES.has(msg.cause)) {
    lensAcked += 1;
    if (roam && roam.rev == null && lensAcked >= roam.seq) roam.rev = msg.rev;
  }
  // Another client's slice move (or a new dataset) wins over this page's pending ones.
  if (!(mine && msg.cause === "set-slices")) slicePos = null;
  if (mine && msg.cause === "set-time") {
    timeAcked += 1;
    if (play.on && timeAcked >= play.seq) play.waitRev = msg.rev;
  }
  reflectState(st);
  if (!info || info.name !== st.dataset) {
    try {
      info = await apiJson(`/api/datasets/${encodeURIComponent(st.dataset)}`);
    } catch (e) {
      V.lastError = e.message;
      return;
    }
    for (const k of ["z", "y", "x"]) {
      SL[k].img = null;
      SL[k].have = null;
    }
  }
  if (!prev || prev.dataset !== st.dataset) {
    clip.planes = [];
    lastClipSent = "";
  }
  syncClipFromState(st);
  if (pending.cutFace == null) $("clip-cutface").checked = (st.cut_face_opacity || 0) > 0;
  drawOverlay();
  drawSphere();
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

main();
