// The control bar: dataset, render mode (+ isosurface value), shading, adaptive quality, image
// scale, samples per voxel, preset, lens on/off, slices in 3D and reset view. Each control sends its scene
// event; every scene state is reflected back into them (so another viewer's change shows here).

import { $ } from "../lib/dom.js";

const MODES = ["composite", "mip", "isosurface"];

/** Returns {nextMode(), setIsosurface(value), toggle(id)} for the keys and the probe. */
export function setupControls(store, outbox) {
  const send = (ev) => outbox.send(ev);

  function quality() {
    const st = store.get().scene;
    const q = st ? { ...st.quality } : { adaptive: true, target_ms: 60 };
    q.adaptive = $("adaptive").checked;
    q.image_scale = parseFloat($("scale").value);
    q.samples_per_voxel = parseFloat($("spv").value);
    return q;
  }

  function mode() {
    const m = $("mode").value;
    if (m !== "isosurface") return { mode: m };
    let v = parseFloat($("iso").value);
    const info = store.get().info;
    if (!Number.isFinite(v)) v = info ? (info.value_range[0] + info.value_range[1]) / 2 : 0;
    return { mode: "isosurface", value: v };
  }
  const sendMode = () => send({ type: "set-mode", mode: mode() });
  $("reset-view").addEventListener("click", () => send({ type: "reset-camera" }));

  $("mode").addEventListener("change", sendMode);
  $("iso").addEventListener("change", sendMode);
  $("shading").addEventListener("change", () => send({ type: "set-shading", enabled: $("shading").checked }));
  for (const id of ["adaptive", "scale", "spv"]) $(id).addEventListener("change", () => send({ type: "set-quality", quality: quality() }));
  // The sliders' numbers, while dragging too.
  const showNumbers = () => {
    $("scale-out").value = Number($("scale").value).toFixed(2);
    $("spv-out").value = Number($("spv").value).toFixed(2);
  };
  for (const id of ["scale", "spv"]) $(id).addEventListener("input", showNumbers);
  $("preset").addEventListener("change", () => {
    const p = $("preset").value;
    if (p) send({ type: "set-preset", preset: p });
  });
  // The lens the scene had last (of this dataset): switching the lens off and on brings it back.
  let lastLens = null;
  $("lens-on").addEventListener("change", () => {
    const st = store.get().scene;
    if (!st) return;
    if (!$("lens-on").checked) return send({ type: "set-lens", region: null });
    const d = [st.dims.x, st.dims.y, st.dims.z];
    if (lastLens && lastLens.dataset === st.dataset && lastLens.region.max.every((v, a) => v <= d[a])) {
      return send({ type: "set-lens", region: lastLens.region });
    }
    // A new lens: a quarter of each side, around the centre.
    const min = d.map((n) => Math.max(0, Math.floor(n / 2) - Math.max(1, Math.floor(n / 8))));
    const max = d.map((n, a) => Math.min(n, Math.max(min[a] + 1, Math.floor(n / 2) + Math.max(1, Math.floor(n / 8)))));
    send({ type: "set-lens", region: { min, max } });
  });
  $("slices-3d").addEventListener("change", () => {
    const st = store.get().scene;
    if (st) send({ type: "set-slices", slices: { ...st.slices, show_in_3d: $("slices-3d").checked } });
  });
  $("dataset").addEventListener("change", () => {
    const d = $("dataset").value;
    const st = store.get().scene;
    if (d && st && d !== st.dataset) send({ type: "set-dataset", dataset: d });
  });

  store.subscribe(["scene"], ({ scene: st }) => {
    if (st.lens) lastLens = { dataset: st.dataset, region: st.lens };
    $("mode").value = st.mode.mode;
    $("iso-label").hidden = st.mode.mode !== "isosurface";
    if (st.mode.mode === "isosurface" && document.activeElement !== $("iso")) $("iso").value = st.mode.value;
    $("shading").checked = st.shading;
    $("adaptive").checked = st.quality.adaptive;
    $("scale").value = st.quality.image_scale;
    $("spv").value = st.quality.samples_per_voxel;
    showNumbers();
    $("lens-on").checked = !!st.lens;
    $("slices-3d").checked = st.slices.show_in_3d;
    if ($("dataset").value !== st.dataset) $("dataset").value = st.dataset;
    // The menu shows the scene's preset; any other function (edited, saved, computed) is "custom".
    const preset = [...$("preset").options].some((o) => o.value && o.value === st.tf.name) ? st.tf.name : "";
    if (document.activeElement !== $("preset")) $("preset").value = preset;
  });

  return {
    /** The next render mode (M). */
    nextMode() {
      $("mode").value = MODES[(MODES.indexOf($("mode").value) + 1) % MODES.length];
      sendMode();
    },
    /** An isosurface at `value` ("iso from probe"). */
    setIsosurface(value) {
      $("iso").value = value;
      $("mode").value = "isosurface";
      send({ type: "set-mode", mode: { mode: "isosurface", value } });
    },
    /** Clicks a checkbox of the bar (L: "lens-on", S: "slices-3d"). */
    toggle(id) {
      $(id).click();
    },
  };
}
