// Transfer-function evaluation shared by the editor (its 1D curve and colour bar) and the
// viewer's colour legend, as voltile-core's `TransferFunction` does it for the 1D part: the
// control points interpolated linearly in RGBA, clamped to the end points outside them.

/** The RGBA (0..1) of the control points of `tf` at data value `v`. */
export function evalPoints(tf, v) {
  const p = tf ? tf.points : [];
  if (!p.length) return [0, 0, 0, 0];
  if (v <= p[0].value) return p[0].rgba;
  if (v >= p[p.length - 1].value) return p[p.length - 1].rgba;
  for (let i = 1; i < p.length; i++) {
    if (v <= p[i].value) {
      const a = p[i - 1];
      const b = p[i];
      const t = b.value > a.value ? (v - a.value) / (b.value - a.value) : 1;
      return a.rgba.map((x, k) => x + (b.rgba[k] - x) * t);
    }
  }
  return [0, 0, 0, 0];
}
