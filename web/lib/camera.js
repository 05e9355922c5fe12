// Camera math of the viewer, as voltile-core does it (crates/core/src/camera.rs): 3-vectors,
// the camera's frame (forward, right, up) and the projection of a world point to the view.

export const sub3 = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
export const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
export const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
/** `a` scaled to unit length, or null for the zero vector. */
export const norm = (a) => {
  const l = Math.hypot(...a);
  return l > 0 ? a.map((v) => v / l) : null;
};

/** The camera frame {forward, right, up}, or null when the camera is degenerate. A mirrored
 * camera (a dataset whose axes are left-handed in physical space) has `right` reversed. */
export function basis(cam) {
  const forward = norm(sub3(cam.target, cam.eye));
  if (!forward) return null;
  const right = norm(cross(forward, cam.up));
  if (!right) return null;
  const up = cross(right, forward);
  return { forward, right: cam.mirror ? right.map((v) => -v) : right, up };
}

/** Projects a world point to fractions of a frame of aspect `aspect` (width / height): [x from
 * the left, y from the top], or null behind a perspective camera. `b` = basis(cam). */
export function project(cam, b, aspect, p) {
  const d = sub3(p, cam.eye);
  const depth = dot(d, b.forward);
  const x = dot(d, b.right);
  const y = dot(d, b.up);
  const proj = cam.projection || { kind: "perspective", fovy_degrees: 45 };
  if (proj.kind === "orthographic") {
    const hh = proj.height / 2;
    return [0.5 + x / (2 * hh * aspect), 0.5 - y / (2 * hh)];
  }
  if (depth <= (cam.near || 0.01)) return null;
  const t = Math.tan(((proj.fovy_degrees || 45) * Math.PI) / 360);
  return [0.5 + x / depth / (2 * t * aspect), 0.5 - y / depth / (2 * t)];
}
