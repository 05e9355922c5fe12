// How the slice panels lie on the screen: which data axis runs along each panel's columns and
// rows, in which direction, what the panel's plane is called, and the anatomical letters at its
// four edges. Pure functions of the dataset's `space` (origin, directions, frame) and the
// display convention, so the panels, their pointer input and the tests share one answer.
//
// Anatomical frames (RAS, LPS) follow the radiology conventions:
//   axial     anterior at the top; the patient's left on the right (radiological, as if seen
//             from the feet) or on the left (neurological, as if seen from above);
//   coronal   superior at the top, left/right as for axial;
//   sagittal  superior at the top, anterior on the left (seen from the patient's left).
// The plane a panel shows is named by the anatomical axis its fixed data axis runs along, so
// a sagittally acquired series has its sagittal plane in the panel of its own z. Oblique
// directions are placed by their dominant component. Without an anatomical frame (seismic,
// microscopy, simulations) the panels keep the data's own layout: the z panel with x to the
// right and y down (rows in data order, as napari and image viewers show them), the y and x
// panels with z up.

/** The conventions a user can choose for anatomical data. */
export const CONVENTIONS = ["radiological", "neurological"];

/** For a panel fixing data axis `a` in the data's own layout: the data axes along its columns
 * (u) and rows (v), and whether rows run down (the server's slice images use this layout). */
export const IMAGE = {
  0: { u: 1, v: 2, down: false },
  1: { u: 0, v: 2, down: false },
  2: { u: 0, v: 1, down: true },
};

const LETTERS = [["L", "R"], ["P", "A"], ["I", "S"]];
const PLANES = ["sagittal", "coronal", "axial"];
const DATA_PLANES = ["y–z", "x–z", "x–y"];

const dominant = (d) => {
  let k = 0;
  for (let i = 1; i < 3; i++) if (Math.abs(d[i]) > Math.abs(d[k])) k = i;
  return k;
};

/** The RAS direction of each data axis, or null when the frame is not anatomical. */
export function rasDirections(space) {
  const frame = space && space.frame;
  if (frame !== "ras" && frame !== "lps") return null;
  const dirs = space.directions || [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  return dirs.map((d) => (frame === "lps" ? [-d[0], -d[1], d[2]] : d.slice()));
}

/** The anatomical letter a RAS vector points to. */
function letter(v) {
  const k = dominant(v);
  return LETTERS[k][v[k] >= 0 ? 1 : 0];
}

/**
 * How the panel fixing data axis `a` (0 x, 1 y, 2 z) lies on the screen:
 *   right, down  {axis, sign}: the data axis growing (sign 1) or shrinking (−1) to the right
 *                and downwards;
 *   plane        "axial", "coronal", "sagittal" (anatomical frames) or "x–y" … (others);
 *   labels       {left, right, top, bottom}: anatomical letters, or null without a frame.
 */
export function panelLayout(a, space, convention = "radiological") {
  const ras = rasDirections(space);
  const ks = ras && ras.map(dominant);
  // Anatomical placement needs the three axes to run along three different anatomical axes.
  if (!ras || new Set(ks).size !== 3) {
    const im = IMAGE[a];
    return {
      right: { axis: im.u, sign: 1 },
      down: { axis: im.v, sign: im.down ? 1 : -1 },
      plane: DATA_PLANES[a],
      labels: ras ? labelsOf(ras, { axis: im.u, sign: 1 }, { axis: im.v, sign: im.down ? 1 : -1 }) : null,
    };
  }
  const K = ks[a];
  const lr = convention === "neurological" ? 1 : -1;
  // The RAS vectors that should point right and down on the screen.
  const wantRight = K === 0 ? [0, -1, 0] : [lr, 0, 0];
  const wantDown = K === 2 ? [0, -1, 0] : [0, 0, -1];
  const along = (want) => {
    const k = dominant(want);
    const b = ks.indexOf(k);
    return { axis: b, sign: Math.sign(ras[b][k]) === Math.sign(want[k]) ? 1 : -1 };
  };
  const right = along(wantRight);
  const down = along(wantDown);
  return { right, down, plane: PLANES[K], labels: labelsOf(ras, right, down) };
}

function labelsOf(ras, right, down) {
  const dir = (s) => ras[s.axis].map((c) => c * s.sign);
  const neg = (v) => v.map((c) => -c);
  const r = dir(right);
  const d = dir(down);
  return { left: letter(neg(r)), right: letter(r), top: letter(neg(d)), bottom: letter(d) };
}

/** A data point's screen position as fractions of the panel's rectangle: `f` holds the
 * point's fraction along each data axis (0..1). */
export function toPanel(layout, f) {
  const { right, down } = layout;
  const X = right.sign > 0 ? f[right.axis] : 1 - f[right.axis];
  const Y = down.sign > 0 ? f[down.axis] : 1 - f[down.axis];
  return [X, Y];
}

/** The inverse of `toPanel` for the two in-plane axes: sets them in `f` (returned). */
export function fromPanel(layout, X, Y, f) {
  const { right, down } = layout;
  f[right.axis] = right.sign > 0 ? X : 1 - X;
  f[down.axis] = down.sign > 0 ? Y : 1 - Y;
  return f;
}

/** The canvas transform that draws the server's slice image (its own layout, `IMAGE[a]`,
 * `w` × `h` pixels) into `rect` laid out as `layout`: [a, b, c, d, e, f] for setTransform. */
export function imageTransform(a, layout, rect, w, h) {
  const im = IMAGE[a];
  // The data fractions at an image position (column fraction p, row fraction q).
  const at = (p, q) => {
    const f = [0.5, 0.5, 0.5];
    f[im.u] = p;
    f[im.v] = im.down ? q : 1 - q;
    const [X, Y] = toPanel(layout, f);
    return [rect.x + X * rect.w, rect.y + Y * rect.h];
  };
  const o = at(0, 0);
  const pu = at(1, 0);
  const pv = at(0, 1);
  return [(pu[0] - o[0]) / w, (pu[1] - o[1]) / w, (pv[0] - o[0]) / h, (pv[1] - o[1]) / h, o[0], o[1]];
}
