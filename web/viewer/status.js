// The status line: the last frame's header (sequence, revision, size, format, refined, image
// scale, samples per voxel, levels) and its stage timings (read, transfer, histogram, render,
// encode, wait), the frame rate, the last error, and the roam latency (last value and the
// median of the last 20). Redrawn with every frame and error, and twice a second.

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
      const t = h.timings;
      parts.push(
        ["", `frame ${h.seq} rev ${h.rev} ${h.width}×${h.height} ${h.format}${h.refined ? " refined" : ""}`],
        [" ", `scale ${h.image_scale.toFixed(2)} spv ${h.samples_per_voxel.toFixed(2)} level ${h.context_level}${h.lens_level != null ? "/" + h.lens_level : ""}`],
        [" | ", `read ${fmt(t.read_ms)} transfer ${fmt(t.transfer_ms)} hist ${fmt(t.histogram_ms)}`],
        [" ", `render ${fmt(t.render_ms)} encode ${fmt(t.encode_ms)}${t.wait_ms != null ? " wait " + fmt(t.wait_ms) : ""} ms`],
        [" | ", `${fps.toFixed(1)} fps`],
      );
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
