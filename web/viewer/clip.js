// Clip planes (button or C): up to 6 planes, each on/off, offset along its normal from the
// volume's centre, azimuth/elevation sliders, an orientation sphere (drag: the normal as seen
// from the camera), flip and x/y/z/view presets, and "cut face shows data" (the scene's
// `cut_face_opacity`: the ray caster draws each cut face in the data's transfer-function colours).
// The local model is {on, az, el, offset} per plane (degrees; offset in half volume diagonals
// from the centre along the normal); the scene holds the enabled planes as point + normal, sent
// coalesced through the outbox, and a change from elsewhere rebuilds the model from the scene
// (the same number of planes moved: off planes keep their places in the list). A new plane, and
// "view", face the camera and cut the near half away.
// Store part `clip`: {planes (copies of the model), sel, panelOpen} for the overlay.

import { basis, dot } from "../lib/camera.js";
import { $ } from "../lib/dom.js";

const MAX_PLANES = 6;

/** The volume box of a scene state: physical size, centre and half diagonal. */
export function volumeBox(st) {
  const d = [st.dims.x, st.dims.y, st.dims.z];
  const s = [st.spacing.x, st.spacing.y, st.spacing.z];
  const size = d.map((n, a) => n * s[a]);
  const centre = size.map((v) => v / 2);
  const half = 0.5 * Math.hypot(...size);
  return { size, centre, half };
}

/** A plane's unit normal from its azimuth and elevation. */
function normalOf(pl) {
  const az = (pl.az * Math.PI) / 180;
  const el = (pl.el * Math.PI) / 180;
  return [Math.cos(el) * Math.cos(az), Math.cos(el) * Math.sin(az), Math.sin(el)];
}

/** A plane of the model as the scene holds it: {point, normal}. */
export function planeGeom(st, pl) {
  const { centre, half } = volumeBox(st);
  const n = normalOf(pl);
  return { point: centre.map((c, a) => c + pl.offset * half * n[a]), normal: n };
}

/** A scene plane {point, normal} as a model plane (on). */
function fromGeom(st, g) {
  const { centre, half } = volumeBox(st);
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

/** Returns {togglePanel(show?)} for the keys. */
export function setupClip(store, outbox) {
  const model = { planes: [], sel: -1 };
  let panelOpen = false;
  const pending = { clip: false, cutFace: null };
  const scene = () => store.get().scene;
  const selPlane = () => model.planes[model.sel];
  const publish = () => store.set({ clip: { planes: model.planes.map((p) => ({ ...p })), sel: model.sel, panelOpen } });
  // A plane facing the camera cuts away the near side (its normal points away from the camera,
  // into the kept half), so the first plane opens the volume where the user looks.
  const facingCamera = (st, b) => fromGeom(st, { point: volumeBox(st).centre, normal: b.forward });
  // The scene planes of the model (the enabled ones, as sent), and those sent whose echo has
  // not come back yet, oldest first.
  const sceneJson = (st) => JSON.stringify(model.planes.filter((p) => p.on).map((p) => planeGeom(st, p)));
  const inFlight = [];

  outbox.addProducer(() => {
    if (!pending.clip) return [];
    pending.clip = false;
    const st = scene();
    const planes = model.planes.filter((p) => p.on).map((p) => planeGeom(st, p));
    inFlight.push(JSON.stringify(planes));
    const ev = { type: "set-clip-planes", planes };
    if (pending.cutFace != null) {
      ev.cut_face_opacity = pending.cutFace;
      pending.cutFace = null;
    }
    return [ev];
  });

  function changed() {
    pending.clip = true;
    outbox.schedule();
    reflect();
    publish();
  }

  function reflect() {
    const sel = $("clip-select");
    sel.innerHTML = "";
    model.planes.forEach((p, i) => {
      const o = document.createElement("option");
      o.value = i;
      o.textContent = `${i + 1}${p.on ? "" : " (off)"}`;
      sel.appendChild(o);
    });
    sel.value = model.sel;
    const pl = selPlane();
    $("clip-controls").hidden = !pl;
    $("clip-remove").disabled = !pl;
    $("clip-add").disabled = model.planes.length >= MAX_PLANES;
    const on = model.planes.filter((p) => p.on).length;
    $("clip-button").textContent = on ? `Clip planes (${on})` : "Clip planes";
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

  function togglePanel(show) {
    const p = $("clip-panel");
    p.hidden = show === undefined ? !p.hidden : !show;
    panelOpen = !p.hidden;
    $("clip-button").setAttribute("aria-pressed", String(panelOpen));
    if (panelOpen && !model.planes.length && scene()) addPlane();
    reflect();
    publish();
  }
  $("clip-button").addEventListener("click", () => togglePanel());
  $("clip-close").addEventListener("click", () => togglePanel(false));

  function addPlane() {
    const st = scene();
    if (model.planes.length >= MAX_PLANES || !st) return;
    // A new plane faces the camera, through the centre, and cuts the near half away.
    const pl = { on: true, az: 0, el: 0, offset: 0 };
    const b = basis(st.camera);
    if (b) Object.assign(pl, facingCamera(st, b), { offset: 0 });
    model.planes.push(pl);
    model.sel = model.planes.length - 1;
    changed();
  }
  $("clip-add").addEventListener("click", addPlane);
  $("clip-remove").addEventListener("click", () => {
    if (model.sel < 0) return;
    model.planes.splice(model.sel, 1);
    model.sel = Math.min(model.sel, model.planes.length - 1);
    changed();
  });
  $("clip-select").addEventListener("change", () => {
    model.sel = parseInt($("clip-select").value, 10);
    reflect();
    publish();
  });

  /** Runs `edit(plane)` on the selected plane, if any, and sends the change. */
  const editSelected = (edit) => (e) => {
    const p = selPlane();
    if (!p || edit(p, e) === false) return;
    changed();
  };
  $("clip-on").addEventListener(
    "change",
    editSelected((p) => {
      p.on = $("clip-on").checked;
    }),
  );
  for (const [id, k] of [["clip-offset", "offset"], ["clip-az", "az"], ["clip-el", "el"]]) {
    $(id).addEventListener(
      "input",
      editSelected((p) => {
        p[k] = parseFloat($(id).value);
      }),
    );
  }
  $("clip-flip").addEventListener(
    "click",
    editSelected((p) => {
      p.az = p.az > 0 ? p.az - 180 : p.az + 180;
      p.el = -p.el;
      p.offset = -p.offset;
    }),
  );
  for (const [id, az, el] of [["clip-x", 0, 0], ["clip-y", 90, 0], ["clip-z", 0, 90]]) {
    $(id).addEventListener(
      "click",
      editSelected((p) => {
        Object.assign(p, { az, el });
      }),
    );
  }
  $("clip-view").addEventListener(
    "click",
    editSelected((p) => {
      const st = scene();
      const b = st && basis(st.camera);
      if (!b) return false;
      const g = facingCamera(st, b);
      Object.assign(p, { az: g.az, el: g.el });
    }),
  );
  $("clip-cutface").addEventListener("change", () => {
    pending.cutFace = $("clip-cutface").checked ? 1 : 0;
    pending.clip = true;
    outbox.schedule();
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
    const st = scene();
    const b = st && basis(st.camera);
    if (!p || !b) return;
    const n = normalOf(p);
    const x = W / 2 + dot(n, b.right) * R;
    const y = W / 2 - dot(n, b.up) * R;
    g.strokeStyle = "#ffcc33";
    g.lineWidth = 2;
    g.beginPath();
    g.moveTo(W / 2, W / 2);
    g.lineTo(x, y);
    g.stroke();
    g.beginPath();
    g.arc(x, y, 5, 0, 2 * Math.PI);
    if (-dot(n, b.forward) >= 0) {
      // The normal points towards the camera.
      g.fillStyle = "#ffcc33";
      g.fill();
    } else g.stroke();
  }
  const sphereAt = editSelected((p, e) => {
    const st = scene();
    const b = st && basis(st.camera);
    if (!b) return false;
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
    const g = fromGeom(st, { point: volumeBox(st).centre, normal: n });
    Object.assign(p, { az: g.az, el: g.el });
  });
  let sphereDrag = false;
  sphere.addEventListener("pointerdown", (e) => {
    sphere.setPointerCapture(e.pointerId);
    sphereDrag = true;
    sphereAt(e);
  });
  sphere.addEventListener("pointermove", (e) => sphereDrag && sphereAt(e));
  sphere.addEventListener("pointerup", () => (sphereDrag = false));
  sphere.addEventListener("pointercancel", () => (sphereDrag = false));

  store.subscribe(["scene"], ({ scene: st, change }, prev) => {
    if (!prev.scene || prev.scene.dataset !== st.dataset) model.planes = [];
    // A new dataset or a (re)joined scene: no echo of an earlier edit is to come.
    if (!prev.scene || prev.scene.dataset !== st.dataset || !change || change.cause == null) inFlight.length = 0;
    const j = JSON.stringify(st.clip_planes);
    // This panel's own edits come back in the order they were sent. While a newer one is on its
    // way the model is ahead of the echo, which is passed over: quick edits neither reorder the
    // list (off planes keep their place) nor land on another plane. Anything else that differs
    // from the model (another client, the movie panel's "go to", a joined scene) replaces it.
    let ahead = false;
    if (change && change.mine && change.cause === "set-clip-planes" && inFlight[0] === j) {
      inFlight.shift();
      ahead = inFlight.length > 0;
    }
    if (!ahead && j !== sceneJson(st)) {
      const on = st.clip_planes.map((g) => fromGeom(st, g));
      if (on.length === model.planes.filter((p) => p.on).length) {
        // The same planes, moved: each takes the place of its enabled plane, off ones stay.
        let k = 0;
        model.planes = model.planes.map((p) => (p.on ? on[k++] : p));
      } else {
        const off = model.planes.filter((p) => !p.on);
        model.planes = on.concat(off).slice(0, MAX_PLANES);
      }
      if (model.sel >= model.planes.length) model.sel = model.planes.length - 1;
      if (model.sel < 0 && model.planes.length) model.sel = 0;
      reflect();
      publish();
    }
    if (pending.cutFace == null) $("clip-cutface").checked = (st.cut_face_opacity || 0) > 0;
    drawSphere();
  });
  publish();
  return { togglePanel };
}
