// Time (datasets with several steps): the time bar's step buttons, play/pause, slider, the
// strip of steps already in memory under it, the `t k / n` counter (with the time in seconds
// when the dataset has a step duration), the rate (steps/s), the mode and what happens at the
// end (once, loop, bounce).
//
// The page that presses play drives the time; the playback settings go into the scene state
// (`set-playback`), so every client of the scene, a wall and a saved scene know them.
//   complete    one `set-time` at a time: the next step is sent once a frame of this one is
//               drawn (never more than one step outstanding; should the frame never come, it
//               goes on after 10 s), and no sooner than the rate's clock allows. The steps keep
//               to that clock, a period apart on average: a quick frame makes up for a slow
//               one, but a step never waits less than the clock allows nor makes up more than
//               one period (no burst after a stall).
//   fixed rate  a step every 1/rate s whatever the frames do; the server draws what is in
//               memory and marks a frame without its lens incomplete (the status line says so).
// The strip is `GET /api/scenes/{id}/cached-steps`, asked for twice a second while playing and
// once after each change of step. Above the slider, a plot of each step's value range and mean
// (`GET /api/datasets/{name}/time-stats`, once per dataset) with a marker at the step shown.

import { apiJson, scenePath } from "../lib/api.js";
import { $ } from "../lib/dom.js";

/** Returns {toggle(on?), step(delta), stats} for the keys and the test hook: `stats` is
 * {on, steps, incomplete, cached, log: [{t, rev, frame_rev, ms, at, timings, image_scale}]}
 * (live; `at`: performance.now() when the step's frame was drawn). */
export function setupPlayback(store, outbox) {
  const stats = { on: false, steps: 0, incomplete: 0, cached: [], timeStats: null, log: [] };
  let sent = 0; // set-time events sent by this page
  let acked = 0; // of those, the ones whose new state came back
  let dragging = false; // the slider is held
  const play = { t: 0, t0: 0, seq: 0, waitRev: null, timer: null, dir: 1, due: 0 }; // due: when the next step may go
  const rate = () => parseFloat($("speed").value) || 5;
  const mode = () => $("play-mode").value;
  const scene = () => store.get().scene;

  function settings() {
    return { playing: stats.on, mode: mode(), rate: rate(), repeat: $("repeat").value };
  }

  function sendSettings() {
    outbox.send({ type: "set-playback", playback: settings() });
  }

  function sendTime(t) {
    sent += 1;
    play.seq = sent;
    play.t = t;
    play.t0 = performance.now();
    play.waitRev = null;
    outbox.send({ type: "set-time", t });
  }

  /** The step after `t` in the playing direction, or null at the end of a `once` series. */
  function after(t, n) {
    let next = t + play.dir;
    if (next >= 0 && next < n) return next;
    const repeat = $("repeat").value;
    if (repeat === "loop") return play.dir > 0 ? 0 : n - 1;
    if (repeat === "bounce" && n > 1) {
      play.dir = -play.dir;
      return t + play.dir;
    }
    return null;
  }

  function next() {
    const st = scene();
    if (!stats.on || !st) return;
    // A browser runs a timer up to a millisecond early (it truncates the delay to whole ms):
    // the clock's step waits out the rest rather than go before it is due.
    const early = play.due - performance.now();
    if (mode() === "complete" && early > 0) {
      clearTimeout(play.timer);
      play.timer = setTimeout(next, Math.ceil(early));
      return;
    }
    const t = after(st.t, st.time_steps);
    if (t == null) return toggle(false);
    sendTime(t);
    const period = 1000 / rate();
    play.due = Math.max(play.due, play.t0 - period) + period;
    clearTimeout(play.timer);
    if (mode() === "fixed-rate") {
      // The next step at the rate, whatever the frames do.
      stats.steps += 1;
      play.timer = setTimeout(next, 1000 / rate());
      return;
    }
    // Should the frame never come (an error), go on after a while rather than stall.
    play.timer = setTimeout(() => {
      if (stats.on) {
        play.waitRev = null;
        next();
      }
    }, 10000);
  }

  function toggle(on) {
    const was = stats.on;
    stats.on = on === undefined ? !stats.on : on;
    $("play").textContent = stats.on ? "❚❚" : "▶"; // (glyphs every DejaVu font has)
    $("play").setAttribute("aria-label", stats.on ? "pause" : "play");
    clearTimeout(play.timer);
    if (scene() && was !== stats.on) sendSettings();
    play.due = performance.now();
    if (stats.on) next();
  }

  function step(d) {
    const st = scene();
    if (!st || st.time_steps <= 1) return;
    toggle(false);
    const t = Math.max(0, Math.min(st.time_steps - 1, st.t + d));
    if (t !== st.t) sendTime(t);
  }

  // The strip of steps in memory.
  let cacheAsked = 0;
  async function refreshCache() {
    const id = store.get().sceneId;
    const st = scene();
    if (!id || !st || st.time_steps <= 1) return;
    const asked = ++cacheAsked;
    try {
      const r = await apiJson(scenePath(id, "cached-steps"));
      if (asked !== cacheAsked) return; // a newer answer is on its way
      stats.cached = r.cached;
      drawCache(r.cached, r.time_steps);
    } catch (_) {
      /* the strip is a hint; the next refresh tries again */
    }
  }
  function drawCache(cached, n) {
    const c = $("time-cache");
    const w = Math.max(1, Math.round(c.clientWidth * (window.devicePixelRatio || 1)));
    if (c.width !== w) c.width = w;
    const g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    g.fillStyle = "rgba(127, 127, 127, 0.25)";
    g.fillRect(0, 0, c.width, c.height);
    g.fillStyle = "#4caf50";
    for (const t of cached) {
      const x0 = Math.floor((t / n) * c.width);
      const x1 = Math.max(x0 + 1, Math.floor(((t + 1) / n) * c.width));
      g.fillRect(x0, 0, x1 - x0, c.height);
    }
  }
  setInterval(() => {
    if (stats.on) refreshCache();
  }, 500);

  // The plot of the steps' statistics.
  let plotOf = null; // the dataset it is of
  async function loadTimeStats(st) {
    if (plotOf === st.dataset) return;
    plotOf = st.dataset;
    stats.timeStats = null;
    try {
      const r = await apiJson(`/api/datasets/${encodeURIComponent(st.dataset)}/time-stats`);
      if (plotOf !== st.dataset) return;
      stats.timeStats = r.steps;
      drawPlot();
    } catch (_) {
      plotOf = null; // try again at the next change
    }
  }
  function drawPlot() {
    const c = $("time-plot");
    const steps = stats.timeStats;
    const st = scene();
    const w = Math.max(1, Math.round(c.clientWidth * (window.devicePixelRatio || 1)));
    if (c.width !== w) c.width = w;
    const g = c.getContext("2d");
    g.clearRect(0, 0, c.width, c.height);
    if (!steps || !steps.length || !st) return;
    const lo = Math.min(...steps.map((s) => s.min));
    const hi = Math.max(...steps.map((s) => s.max));
    const n = steps.length;
    const x = (t) => (n > 1 ? (t / (n - 1)) * (c.width - 2) + 1 : c.width / 2);
    const y = (v) => (hi > lo ? c.height - 1 - ((v - lo) / (hi - lo)) * (c.height - 2) : c.height / 2);
    g.fillStyle = "rgba(100, 160, 255, 0.3)";
    g.beginPath();
    steps.forEach((s, t) => (t ? g.lineTo(x(t), y(s.max)) : g.moveTo(x(t), y(s.max))));
    for (let t = n - 1; t >= 0; t--) g.lineTo(x(t), y(steps[t].min));
    g.closePath();
    g.fill();
    g.strokeStyle = "#8ab4ff";
    g.lineWidth = 1.5;
    g.beginPath();
    steps.forEach((s, t) => (t ? g.lineTo(x(t), y(s.mean)) : g.moveTo(x(t), y(s.mean))));
    g.stroke();
    g.fillStyle = "#ffcc00";
    g.fillRect(Math.round(x(Math.min(st.t, n - 1))) - 1, 0, 2, c.height);
  }

  function counter(st, t) {
    const info = store.get().info;
    const dt = info && info.time_step_seconds;
    const secs = dt ? ` · ${+(t * dt).toPrecision(4)} s` : "";
    return `t ${t} / ${st.time_steps - 1}${secs}`;
  }

  store.subscribe(["scene"], ({ scene: st, change, rev }) => {
    if (change.mine && change.cause === "set-time") {
      acked += 1;
      if (stats.on && acked >= play.seq) play.waitRev = rev;
    }
    // (the strip changes with the step and with what is shown: not with every camera move)
    if (["set-time", "set-dataset", "set-levels", "set-lens", "move-lens", "resize-lens", null].includes(change.cause)) refreshCache();
    // Another client's playback settings are shown here too (this page drives only its own).
    if (!change.mine && st.playback) {
      $("play-mode").value = st.playback.mode;
      $("repeat").value = st.playback.repeat;
      if ([...$("speed").options].some((o) => +o.value === st.playback.rate)) $("speed").value = String(st.playback.rate);
    }
    $("time-bar").hidden = st.time_steps <= 1;
    // The legend and the overlay's marks sit above it (style.css, overlay.js).
    const lift = st.time_steps > 1 ? $("time-bar").offsetHeight + 8 : 0;
    $("time-bar").parentElement.style.setProperty("--below-time-bar", `${lift}px`);
    if (st.time_steps > 1) {
      loadTimeStats(st);
      drawPlot();
    }
    $("time").max = Math.max(0, st.time_steps - 1);
    if (document.activeElement !== $("time") || !dragging) $("time").value = st.t;
    $("time-counter").textContent = counter(st, st.t);
  });

  // The dataset's info (its step duration) may come after the state.
  store.subscribe(["info"], () => {
    const st = scene();
    if (st) $("time-counter").textContent = counter(st, st.t);
  });

  store.subscribe(["frame"], ({ frame: h }) => {
    if (!h) return;
    if (stats.on && h.complete === false) stats.incomplete += 1;
    if (!stats.on || mode() !== "complete" || play.waitRev == null || h.rev < play.waitRev) return;
    const now = performance.now();
    stats.log.push({ t: play.t, rev: play.waitRev, frame_rev: h.rev, ms: now - play.t0, at: now, timings: h.timings, image_scale: h.image_scale });
    if (stats.log.length > 200) stats.log.shift();
    stats.steps += 1;
    play.waitRev = null;
    clearTimeout(play.timer);
    play.timer = setTimeout(next, Math.max(0, Math.ceil(play.due - now)));
  });

  $("play").addEventListener("click", () => toggle());
  $("step-back").addEventListener("click", () => step(-1));
  $("step-fwd").addEventListener("click", () => step(1));
  for (const id of ["speed", "play-mode", "repeat"]) {
    $(id).addEventListener("change", () => {
      play.dir = 1;
      if (scene()) sendSettings();
    });
  }
  $("time").addEventListener("pointerdown", () => (dragging = true));
  $("time").addEventListener("pointerup", () => (dragging = false));
  $("time").addEventListener("input", () => {
    toggle(false);
    const t = parseInt($("time").value, 10);
    const st = scene();
    if (st) $("time-counter").textContent = counter(st, t);
    if (st && t !== st.t) sendTime(t);
  });

  return { toggle, step, stats };
}
