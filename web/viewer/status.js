// The status line, in plain words: whether the picture is sharp or a preview, its size, the
// detail of the volume and of the lens, the stages that took time (reading, transfer,
// histogram, render, encoding, waiting), the frame rate while frames arrive ("idle" at rest),
// the last error, and the roam latency (last value and the median of the last 20). The frame
// and revision numbers are in its tooltip. Redrawn with every frame and error, and twice a second.

import { $ } from "../lib/dom.js";

function fmt(ms) {
  return ms >= 100 ? ms.toFixed(0) : ms.toFixed(1);
}

function median(a) {
  if (!a.length) return NaN;
  const s = [...a].sort((x, y) => x - y);
  const m = s.length >> 1;
  return s.length % 2 ? s[m] : (s[m - 1] + s[m]) / 2;
}

/** Fills `el` with `parts` ([separator, text]): each part stays on one line, and a narrow
 * window wraps the status line between parts. */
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

/** Why a scene's lens shows nothing finer than the volume around it, or null when it does (or
 * there is no lens). */
export function lensNote(st, h) {
  if (!st || !st.lens || h.lens_level != null) return null;
  if (h.context_level === 0) return "the lens adds no detail: the whole volume is already at full resolution";
  return "the lens adds no detail: no finer level of it fits the lens budget (make it smaller with −)";
}

/** `connected()` says whether the scene socket is open; `roams` is the lens's list. */
export function setupStatus(store, connected, roams) {
  const statusEl = $("status");
  const roamEl = $("roam");
  const frameTimes = []; // arrival times of the last frames, for fps

  function update() {
    const { frame: h, error } = store.get();
    const now = performance.now();
    while (frameTimes.length && now - frameTimes[0] > 2000) frameTimes.shift();
    const n = frameTimes.length;
    const fps = n > 1 ? ((n - 1) * 1000) / (frameTimes[n - 1] - frameTimes[0]) : 0;
    const parts = [];
    if (h) {
      // Plain words: how sharp the picture is, how much detail it shows, where the time went
      // (only the stages that took any), and the frame rate while frames arrive.
      const t = h.timings;
      const detail = (level) => (level === 0 ? "full resolution" : `1/${2 ** level} resolution (level ${level})`);
      let quality = h.refined ? "sharp" : "preview while moving";
      if (h.image_scale < 0.999) quality += `, ${Math.round(h.image_scale * 100)}% of the pixels`;
      if (Math.abs(h.samples_per_voxel - 1) > 1e-3) quality += `, ${+h.samples_per_voxel.toFixed(2)} samples per voxel`;
      parts.push(["", `${quality} · ${h.width}×${h.height}`]);
      parts.push([" · ", `volume at ${detail(h.context_level)}${h.lens_level != null ? `, lens at ${detail(h.lens_level)}` : ""}`]);
      // Fixed-rate playback left out a lens that was not in memory yet.
      if (h.complete === false) parts.push([" · ", "incomplete: the lens is not loaded yet"]);
      else {
        const note = lensNote(store.get().scene, h);
        if (note) parts.push([" · ", note]);
      }
      const stages = [
        ["reading", t.read_ms], ["transfer", t.transfer_ms], ["histogram", t.histogram_ms],
        ["render", t.render_ms], ["encoding", t.encode_ms], ["waiting", t.wait_ms],
      ].filter(([, ms]) => ms != null && ms >= 0.05);
      if (stages.length) parts.push([" · ", stages.map(([name, ms]) => `${name} ${fmt(ms)} ms`).join(", ")]);
      parts.push([" · ", n > 1 ? `${fps.toFixed(1)} frames/s` : "idle"]);
      statusEl.title = `frame ${h.seq} of revision ${h.rev}, ${h.format}`;
    } else {
      parts.push(["", connected() ? "connected, waiting for the first frame…" : "connecting…"]);
    }
    if (error) parts.push(["  ", "⚠ " + error]);
    setParts(statusEl, parts);
    statusEl.classList.toggle("error", !!error && !h);
    const r = roams[roams.length - 1];
    if (r) {
      const ms = roams.slice(-20).map((x) => x.ms);
      setParts(roamEl, [
        [" | ", `roam ${fmt(r.ms)} ms (first ${fmt(r.first_ms)}),`],
        [" ", `median ${fmt(median(ms))} of ${ms.length}`],
      ]);
    }
  }

  store.subscribe(["frame"], ({ frame }) => {
    if (frame) frameTimes.push(performance.now());
    update();
  });
  store.subscribe(["error", "closedAt"], update);
  setInterval(update, 500);
}
