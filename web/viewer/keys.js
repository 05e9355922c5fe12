// The keyboard shortcuts and the help overlay (? or H shows them all; Esc closes it and unpins
// a probe). With the 3D view focused (or nothing): arrows move the lens in x/y, PageUp/PageDown
// in z, +/- resize it, shift+arrows orbit by 5°, z/Z zoom. Anywhere but in a text field: L lens
// on/off, S slices in 3D, R reset the view, M next render mode, C clip-plane panel, V movie panel, K add a movie
// keyframe, D dataset information, P screenshot, I isosurface from the probe, space
// play/pause, [ / ] previous / next time step.

import { $ } from "../lib/dom.js";

/** Whether a key event goes to a text field (which keeps its keys). */
function typing(e) {
  const t = e.target;
  if (!t || !t.tagName) return false;
  if (t.tagName === "TEXTAREA" || t.tagName === "SELECT") return true;
  return t.tagName === "INPUT" && !["checkbox", "button"].includes(t.type);
}

/** `f` holds the features the keys drive: lens, clip, probe, controls, playback, movie, info. */
export function setupKeys(store, outbox, canvas, f) {
  const help = $("help");
  const toggleHelp = () => (help.hidden = !help.hidden);
  $("help-button").addEventListener("click", toggleHelp);
  $("help-close").addEventListener("click", () => (help.hidden = true));
  help.addEventListener("click", (e) => {
    if (e.target === help) help.hidden = true;
  });

  // Keys of the 3D view (focused, or nothing focused).
  const ORBIT = { ArrowLeft: [-5, 0], ArrowRight: [5, 0], ArrowUp: [0, 5], ArrowDown: [0, -5] };
  const LENS_MOVES = { ArrowLeft: [0, -1], ArrowRight: [0, 1], ArrowUp: [1, 1], ArrowDown: [1, -1], PageUp: [2, 1], PageDown: [2, -1] };
  const viewKey = (e) => {
    if (e.shiftKey && ORBIT[e.key]) outbox.send({ type: "orbit", dx_degrees: ORBIT[e.key][0], dy_degrees: ORBIT[e.key][1] });
    else if (LENS_MOVES[e.key]) f.lens.move(...LENS_MOVES[e.key], e.key);
    else if (e.key === "+" || e.key === "=") f.lens.resize(1.25, e.key);
    else if (e.key === "-" || e.key === "_") f.lens.resize(0.8, e.key);
    else if (e.key === "z") outbox.send({ type: "zoom", factor: 1.2 });
    else if (e.key === "Z") outbox.send({ type: "zoom", factor: 1 / 1.2 });
    else return false;
    return true;
  };
  // Keys of the whole page.
  const pageKey = (e) => {
    const st = store.get().scene;
    const k = e.key.length === 1 ? e.key.toLowerCase() : e.key;
    if (e.key === "?" || e.key === "h") toggleHelp();
    else if (k === "c") f.clip.togglePanel();
    else if (k === "v") f.movie.togglePanel();
    else if (k === "k") f.movie.addKey();
    else if (k === "d") f.info.togglePanel();
    else if (k === "r") outbox.send({ type: "reset-camera" });
    else if (k === "p") $("shot").click();
    else if (k === "l") f.controls.toggle("lens-on");
    else if (k === "s") f.controls.toggle("slices-3d");
    else if (k === "i") f.probe.isoFromProbe();
    else if (k === "m") f.controls.nextMode();
    else if (e.key === " " && st && st.time_steps > 1) f.playback.toggle();
    else if (e.key === "]" && st) f.playback.step(1);
    else if (e.key === "[" && st) f.playback.step(-1);
    else return false;
    return true;
  };

  document.addEventListener("keydown", (e) => {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    if (e.key === "Escape") {
      help.hidden = true;
      f.probe.unpin();
      return;
    }
    if (typing(e)) return;
    const inView = e.target === canvas || e.target === document.body;
    if ((inView && viewKey(e)) || pageKey(e)) e.preventDefault();
  });
}
