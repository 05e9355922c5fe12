// Time (datasets with several steps): the time bar's slider, play/pause, speed (steps/s), loop
// and the `t k / n` counter. Playback sends one `set-time` at a time and waits until a frame of
// that revision is drawn before the next step (never more than one step outstanding; should the
// frame never come, it goes on after 10 s).

import { $ } from "../lib/dom.js";

/** Returns {toggle(on?), step(delta), stats} for the keys and the test hook: `stats` is
 * {on, steps, log: [{t, rev, frame_rev, ms}]} (live). */
export function setupPlayback(store, outbox) {
  const stats = { on: false, steps: 0, log: [] };
  let sent = 0; // set-time events sent by this page
  let acked = 0; // of those, the ones whose new state came back
  let dragging = false; // the slider is held
  const play = { t: 0, t0: 0, seq: 0, waitRev: null, timer: null };
  const speed = () => parseFloat($("speed").value) || 5;
  const scene = () => store.get().scene;

  function sendTime(t) {
    sent += 1;
    play.seq = sent;
    play.t = t;
    play.t0 = performance.now();
    play.waitRev = null;
    outbox.send({ type: "set-time", t });
  }

  function next() {
    const st = scene();
    if (!stats.on || !st) return;
    let t = st.t + 1;
    if (t >= st.time_steps) {
      if (!$("loop").checked) return toggle(false);
      t = 0;
    }
    sendTime(t);
    // Should the frame never come (an error), go on after a while rather than stall.
    clearTimeout(play.timer);
    play.timer = setTimeout(() => {
      if (stats.on) {
        play.waitRev = null;
        next();
      }
    }, 10000);
  }

  function toggle(on) {
    stats.on = on === undefined ? !stats.on : on;
    $("play").textContent = stats.on ? "⏸" : "▶";
    $("play").setAttribute("aria-label", stats.on ? "pause" : "play");
    clearTimeout(play.timer);
    if (stats.on) next();
  }

  function step(d) {
    const st = scene();
    if (!st || st.time_steps <= 1) return;
    toggle(false);
    const t = Math.max(0, Math.min(st.time_steps - 1, st.t + d));
    if (t !== st.t) sendTime(t);
  }

  store.subscribe(["scene"], ({ scene: st, change, rev }) => {
    if (change.mine && change.cause === "set-time") {
      acked += 1;
      if (stats.on && acked >= play.seq) play.waitRev = rev;
    }
    $("time-bar").hidden = st.time_steps <= 1;
    $("time").max = Math.max(0, st.time_steps - 1);
    if (document.activeElement !== $("time") || !dragging) $("time").value = st.t;
    $("time-counter").textContent = `t ${st.t} / ${st.time_steps - 1}`;
  });

  store.subscribe(["frame"], ({ frame: h }) => {
    if (!h || !stats.on || play.waitRev == null || h.rev < play.waitRev) return;
    const now = performance.now();
    stats.log.push({ t: play.t, rev: play.waitRev, frame_rev: h.rev, ms: now - play.t0 });
    if (stats.log.length > 200) stats.log.shift();
    stats.steps += 1;
    play.waitRev = null;
    clearTimeout(play.timer);
    play.timer = setTimeout(next, Math.max(0, 1000 / speed() - (now - play.t0)));
  });

  $("play").addEventListener("click", () => toggle());
  $("time").addEventListener("pointerdown", () => (dragging = true));
  $("time").addEventListener("pointerup", () => (dragging = false));
  $("time").addEventListener("input", () => {
    toggle(false);
    const t = parseInt($("time").value, 10);
    const st = scene();
    $("time-counter").textContent = `t ${t} / ${st ? st.time_steps - 1 : 0}`;
    if (st && t !== st.t) sendTime(t);
  });

  return { toggle, step, stats };
}
