// The crop box, in the clip-plane panel: on/off and, per axis, the first and the last level-0
// voxel kept. The scene holds it as `crop` (a half-open region, or null), sent as `set-crop`
// coalesced through the outbox while a slider moves; the renderer draws only what lies inside
// (the clip planes still apply there). A crop from elsewhere (another client, a joined scene, a
// new dataset) moves the sliders, unless one of them is being dragged here.

import { $ } from "../lib/dom.js";

const AXES = ["x", "y", "z"];

export function setupCrop(store, outbox) {
  const scene = () => store.get().scene;
  const dimsOf = (st) => [st.dims.x, st.dims.y, st.dims.z];
  const slider = (a, end) => $(`crop-${a}-${end}`);
  let pending = false;
  let dragging = false;

  /** The region the sliders show: [min, max) in level-0 voxels. */
  function region() {
    return {
      min: AXES.map((a) => +slider(a, "min").value),
      max: AXES.map((a) => +slider(a, "max").value + 1),
    };
  }

  function outputs() {
    for (const a of AXES) for (const end of ["min", "max"]) $(`crop-${a}-${end}-out`).textContent = slider(a, end).value;
    $("crop-controls").classList.toggle("off", !$("crop-on").checked);
  }

  /** Shows a scene's crop (or the whole volume when it has none). */
  function reflect(st) {
    const d = dimsOf(st);
    const r = st.crop || { min: [0, 0, 0], max: d };
    AXES.forEach((a, i) => {
      for (const end of ["min", "max"]) slider(a, end).max = String(d[i] - 1);
      slider(a, "min").value = String(r.min[i]);
      slider(a, "max").value = String(r.max[i] - 1);
    });
    $("crop-on").checked = !!st.crop;
    outputs();
  }

  outbox.addProducer(() => {
    if (!pending) return [];
    pending = false;
    return [{ type: "set-crop", region: $("crop-on").checked ? region() : null }];
  });
  const send = () => {
    pending = true;
    outbox.schedule();
  };

  AXES.forEach((a) => {
    for (const end of ["min", "max"]) {
      const s = slider(a, end);
      s.addEventListener("input", () => {
        dragging = true;
        // The two ends never cross: the other one gives way.
        const lo = slider(a, "min");
        const hi = slider(a, "max");
        if (+lo.value > +hi.value) (end === "min" ? hi : lo).value = s.value;
        $("crop-on").checked = true;
        outputs();
        send();
      });
      s.addEventListener("change", () => (dragging = false));
    }
  });
  $("crop-on").addEventListener("change", () => {
    outputs();
    send();
  });
  $("crop-reset").addEventListener("click", () => {
    const st = scene();
    if (!st) return;
    reflect({ ...st, crop: null });
    send();
  });

  store.subscribe(["scene"], ({ scene: st }) => {
    if (st && !dragging && !pending) reflect(st);
  });
}
