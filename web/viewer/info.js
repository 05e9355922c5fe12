// The dataset information panel (Info button, or D) and the screenshot button (P).
//   info        the scene dataset's dimensions, spacing with units, voxel type, value range,
//               time steps, orientation (which anatomical or world direction each data axis
//               runs along), levels, size on disk, source and import date, from the `info`
//               store part (GET /api/datasets/{name}); under it the vertical exaggeration (the
//               scene's `exaggeration` of one axis: event set-exaggeration), on the axis in a
//               unit of time when one is (a seismic cube's samples), else z;
//   screenshot  a full-quality PNG of the scene rendered by the server at the chosen size
//               (GET /api/scenes/{id}/frame?format=png), downloaded under the dataset's name.

import { scenePath, withToken } from "../lib/api.js";
import { $ } from "../lib/dom.js";

/** Letters of each world axis's negative and positive ends in an anatomical frame. */
const ENDS = {
  ras: [["L", "R"], ["P", "A"], ["I", "S"]],
  lps: [["R", "L"], ["A", "P"], ["I", "S"]],
};

/** Where data axis `a` (unit direction `d` in the frame's world axes) runs: "L→R" for the
 * frame's ends, or the world axis it follows ("+x") when the frame is unspecified; the
 * dominant world axis names an oblique direction. */
export function axisRuns(d, frame) {
  let k = 0;
  for (let i = 1; i < 3; i++) if (Math.abs(d[i]) > Math.abs(d[k])) k = i;
  const sign = d[k] >= 0;
  const ends = ENDS[frame];
  const oblique = Math.abs(d[k]) < 0.999 ? " (oblique)" : "";
  if (!ends) return `${sign ? "+" : "−"}${"xyz"[k]}${oblique}`;
  const [neg, pos] = ends[k];
  return (sign ? `${neg}→${pos}` : `${pos}→${neg}`) + oblique;
}

/** Short names of the UDUNITS lengths the formats write. */
export const UNIT_SHORT = { millimeter: "mm", micrometer: "µm", micron: "µm", nanometer: "nm", centimeter: "cm", meter: "m", kilometer: "km", angstrom: "Å", foot: "ft", inch: "in" };

/** The short name of a unit (as written when it has none). */
export function shortUnit(u) {
  return u ? UNIT_SHORT[u] || u : "";
}

/** A number for the panel: up to 6 significant digits, no trailing zeros. */
function num(v) {
  if (v == null || !Number.isFinite(v)) return "—";
  return String(Number(v.toPrecision(6)));
}

function bytes(n) {
  const units = ["B", "KiB", "MiB", "GiB", "TiB"];
  let i = 0;
  while (n >= 1024 && i < units.length - 1) {
    n /= 1024;
    i++;
  }
  return `${i ? n.toFixed(1) : n} ${units[i]}`;
}

/** The rows of the information panel for a dataset's info: [[label, text], ...]. */
export function infoRows(info) {
  const d = info.dims;
  const s = info.spacing;
  const sp = info.space || {};
  const units = (sp.units || [null, null, null]).map(shortUnit);
  // "1 × 1 × 2 mm" when the axes share a unit, else each number with its own.
  const triple = (v) => {
    if (units.every((u) => u === units[0])) return `${v.map(num).join(" × ")}${units[0] ? " " + units[0] : ""}`;
    return v.map((x, i) => `${num(x)}${units[i] ? " " + units[i] : ""}`).join(" × ");
  };
  const unit = (i) => (units[i] ? ` ${units[i]}` : "");
  const rows = [
    ["dataset", info.name],
    ["dimensions", `${d.x} × ${d.y} × ${d.z} voxels`],
    ["spacing", triple([s.x, s.y, s.z])],
    ["extent", triple([d.x * s.x, d.y * s.y, d.z * s.z])],
    ["type", info.voxel_type],
    ["value range", `${num(info.value_range[0])} … ${num(info.value_range[1])}`],
  ];
  if (info.time_steps > 1) {
    const dt = info.time_step_seconds ? `, ${num(info.time_step_seconds)} s apart` : "";
    rows.push(["time steps", `${info.time_steps}${dt}`]);
  }
  const frame = sp.frame || "unspecified";
  const dirs = sp.directions || [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  const runs = dirs.map((dir, a) => `${"xyz"[a]} ${axisRuns(dir, frame)}`).join(", ");
  rows.push(["orientation", frame === "unspecified" ? `not given (${runs})` : `${frame.toUpperCase()}: ${runs}`]);
  if (sp.origin) rows.push(["origin", `(${sp.origin.map(num).join(", ")})${unit(0)}`]);
  rows.push(["levels", info.levels.map((l) => `${l.dims.x}×${l.dims.y}×${l.dims.z}`).join(", ")]);
  rows.push(["on disk", `${bytes(info.size_on_disk_bytes)} (${info.compression})`]);
  rows.push(["source", info.source || "—"]);
  rows.push(["imported", info.created || "—"]);
  return rows;
}

/** Units of time, as the formats write them. */
const TIME_UNITS = new Set(["millisecond", "second", "microsecond", "nanosecond", "minute", "hour"]);

/** The axis a vertical exaggeration stretches first: the one axis in a unit of time (a seismic
 * cube's samples), else z. */
export function verticalAxis(info) {
  const units = (info && info.space && info.space.units) || [];
  const timed = [0, 1, 2].filter((a) => TIME_UNITS.has(units[a]));
  return timed.length === 1 ? timed[0] : 2;
}

/** Sets up the info panel, its exaggeration control and the screenshot button. */
export function setupInfo(store, outbox) {
  function reflect() {
    const info = store.get().info;
    const t = $("info-table");
    t.innerHTML = "";
    if (!info) return;
    for (const [k, v] of infoRows(info)) {
      const tr = document.createElement("tr");
      const th = document.createElement("th");
      th.textContent = k;
      const td = document.createElement("td");
      td.textContent = v;
      tr.append(th, td);
      t.appendChild(tr);
    }
  }
  function togglePanel(show) {
    const p = $("info-panel");
    p.hidden = show === undefined ? !p.hidden : !show;
    $("info-button").setAttribute("aria-pressed", String(!p.hidden));
  }
  $("info-button").addEventListener("click", () => togglePanel());
  $("info-close").addEventListener("click", () => togglePanel(false));
  store.subscribe(["info"], reflect);

  // Vertical exaggeration: the factor of the chosen axis (the others 1).
  const axisSel = $("exaggeration-axis");
  const factorIn = $("exaggeration");
  function labelAxes() {
    const info = store.get().info;
    const units = (info && info.space && info.space.units) || [];
    for (const o of axisSel.options) {
      const u = shortUnit(units[Number(o.value)]);
      o.textContent = `${"xyz"[Number(o.value)]}${u ? ` (${u})` : ""}`;
    }
    axisSel.value = String(verticalAxis(info));
  }
  function reflectExaggeration() {
    const st = store.get().scene;
    const ex = (st && st.exaggeration) || [1, 1, 1];
    // A stretched axis shows itself; otherwise the choice stays.
    const a = ex.findIndex((f) => f !== 1);
    if (a >= 0) axisSel.value = String(a);
    if (document.activeElement !== factorIn) factorIn.value = String(Number(ex[Number(axisSel.value)].toPrecision(4)));
  }
  function sendExaggeration() {
    const f = parseFloat(factorIn.value);
    if (!(f >= 0.01 && f <= 100)) return;
    const factors = [1, 1, 1];
    factors[Number(axisSel.value)] = f;
    outbox.send({ type: "set-exaggeration", factors });
  }
  factorIn.addEventListener("change", sendExaggeration);
  axisSel.addEventListener("change", sendExaggeration);
  store.subscribe(["info"], labelAxes);
  store.subscribe(["scene"], reflectExaggeration);

  // Screenshot: the server renders the scene at full quality at the chosen size.
  $("shot").addEventListener("click", () => {
    const id = store.get().sceneId;
    const st = store.get().scene;
    if (!id || !st) return;
    let [w, h] = $("shot-size").value.split("x").map(Number);
    if (!w) {
      const c = $("canvas");
      const dpr = window.devicePixelRatio || 1;
      w = Math.round(c.clientWidth * dpr);
      h = Math.round(c.clientHeight * dpr);
    }
    const a = $("shot-link");
    a.href = withToken(`${scenePath(id, "frame")}?width=${w}&height=${h}&format=png`);
    a.download = `${st.dataset}-${id}-t${st.t}-${w}x${h}.png`;
    a.click();
  });
  return { togglePanel };
}
