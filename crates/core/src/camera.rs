//! Cameras and view frusta: perspective (vertical field of view, default 45°) and orthographic
//! projections, look-at and orbit construction, trackball helpers for viewers (rotate, pan, zoom
//! from pointer deltas), off-axis sub-frusta for the tiles of a larger display (seed §3.4.2) and
//! parallel-axis asymmetric frusta for passive stereo (seed §3.4.1).
//!
//! A [`Frustum`] is the window `[left, right] × [bottom, top]` on the near plane in view space
//! (x right, y up, looking along −z), as OpenGL's `glFrustum` / `glOrtho` take it. A tile's frustum
//! is the full display's frustum scaled by the tile's extent ([`Frustum::sub_tile`]); a stereo eye
//! is the mono camera moved by half the eye separation along its right vector with the window
//! shifted so that both eyes agree on the focal plane ([`Camera::eye_view`]). Renderers that need a
//! tiled image to match the full image bit for bit should generate rays from the *full* frustum
//! and the tile's pixel offset ([`Camera::ray`]) rather than from the sub-frustum.
//!
//! Everything is f64 and has no dependencies beyond serde.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors from an unusable camera.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CameraError {
    #[error("camera is invalid: {0}")]
    Invalid(String),
}

pub type Vec3 = [f64; 3];

#[inline]
pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
pub fn length(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}
/// `a / |a|`, or `None` for a zero or non-finite vector.
pub fn normalize(a: Vec3) -> Option<Vec3> {
    let l = length(a);
    (l.is_finite() && l > 0.0).then(|| scale(a, 1.0 / l))
}

/// Rotates `v` about the unit `axis` by `angle` radians (Rodrigues).
pub fn rotate_about(v: Vec3, axis: Vec3, angle: f64) -> Vec3 {
    let (s, c) = angle.sin_cos();
    let k = axis;
    add(
        add(scale(v, c), scale(cross(k, v), s)),
        scale(k, dot(k, v) * (1.0 - c)),
    )
}

/// The projection of a camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Projection {
    /// Perspective with a vertical field of view.
    Perspective { fovy_degrees: f64 },
    /// Parallel projection showing `height` world units vertically.
    Orthographic { height: f64 },
}

impl Default for Projection {
    fn default() -> Self {
        Projection::Perspective { fovy_degrees: 45.0 }
    }
}

/// Which eye of a stereo pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Eye {
    Left,
    Right,
}

/// Passive-stereo parameters (seed §3.4.1): parallel view directions, asymmetric frusta.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stereo {
    /// Distance between the eyes, in world units.
    pub eye_separation: f64,
    /// Distance of the zero-parallax (screen) plane from the eyes, in world units.
    pub focal_distance: f64,
}

/// A viewing window on the near plane, in view space (x right, y up, looking along −z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Frustum {
    pub left: f64,
    pub right: f64,
    pub bottom: f64,
    pub top: f64,
    pub near: f64,
    pub far: f64,
    pub orthographic: bool,
}

/// A rectangle of pixels, `x`, `y` from the top-left corner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PixelRect {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl PixelRect {
    pub fn new(x: u32, y: u32, width: u32, height: u32) -> PixelRect {
        PixelRect {
            x,
            y,
            width,
            height,
        }
    }
    /// The whole image.
    pub fn full(width: u32, height: u32) -> PixelRect {
        PixelRect {
            x: 0,
            y: 0,
            width,
            height,
        }
    }
    pub fn pixels(&self) -> u64 {
        self.width as u64 * self.height as u64
    }
}

#[inline]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    // Exact at t = 0 and t = 1, and the same expression for a shared edge of two tiles.
    a * (1.0 - t) + b * t
}

impl Frustum {
    pub fn width(&self) -> f64 {
        self.right - self.left
    }
    pub fn height(&self) -> f64 {
        self.top - self.bottom
    }

    /// The off-axis sub-frustum of a tile (seed §3.4.2): the part of this frustum covered by
    /// `tile` within a display of `full_width` × `full_height` pixels (tile y from the top).
    /// Shared edges of neighbouring tiles are bitwise equal, and the outer edges equal this
    /// frustum's, so tiles partition the frustum exactly.
    pub fn sub_tile(&self, tile: PixelRect, full_width: u32, full_height: u32) -> Frustum {
        let (w, h) = (full_width.max(1) as f64, full_height.max(1) as f64);
        let tx0 = tile.x as f64 / w;
        let tx1 = (tile.x as f64 + tile.width as f64) / w;
        let ty0 = tile.y as f64 / h;
        let ty1 = (tile.y as f64 + tile.height as f64) / h;
        Frustum {
            left: lerp(self.left, self.right, tx0),
            right: lerp(self.left, self.right, tx1),
            top: lerp(self.top, self.bottom, ty0),
            bottom: lerp(self.top, self.bottom, ty1),
            ..*self
        }
    }

    /// The point on the near-plane window at fractions (`fx` from left, `fy` from top).
    #[inline]
    pub fn window_point(&self, fx: f64, fy: f64) -> (f64, f64) {
        (
            lerp(self.left, self.right, fx),
            lerp(self.top, self.bottom, fy),
        )
    }
}

/// An orthonormal camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Basis {
    pub right: Vec3,
    pub up: Vec3,
    /// Viewing direction (towards the target).
    pub forward: Vec3,
}

/// A camera: position, target, up hint, projection and clip distances (world units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub eye: Vec3,
    pub target: Vec3,
    pub up: Vec3,
    #[serde(default)]
    pub projection: Projection,
    #[serde(default = "default_near")]
    pub near: f64,
    #[serde(default = "default_far")]
    pub far: f64,
    /// A left-handed view: screen right is the opposite of `forward × up`, so the picture is
    /// mirrored left to right. Cameras of a dataset whose index axes are left-handed in
    /// physical space ([`crate::Space::is_left_handed`]: a scan stored with one axis reversed)
    /// carry it. The world is the index grid scaled by the spacing, which mirrors such a
    /// dataset, and the mirrored view shows it as it is in physical space. Everything that
    /// takes the camera's frame from [`Camera::basis`] (rays, projection, stereo eyes,
    /// trackball and pan) follows.
    #[serde(default)]
    pub mirror: bool,
}

fn default_near() -> f64 {
    0.01
}
fn default_far() -> f64 {
    1e6
}

impl Camera {
    /// A 45° perspective camera at `eye` looking at `target`.
    pub fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Camera {
        Camera {
            eye,
            target,
            up,
            projection: Projection::default(),
            near: default_near(),
            far: default_far(),
            mirror: false,
        }
    }

    /// A camera on a sphere around `target`: azimuth about +z from +x... measured in the x-y
    /// plane from −y (so az = 0, el = 0 looks along +y), elevation towards +z, at `distance`.
    /// z is up.
    pub fn orbit(
        target: Vec3,
        distance: f64,
        azimuth_degrees: f64,
        elevation_degrees: f64,
    ) -> Camera {
        let (az, el) = (azimuth_degrees.to_radians(), elevation_degrees.to_radians());
        let dir = [az.sin() * el.cos(), -az.cos() * el.cos(), el.sin()];
        let eye = add(target, scale(dir, distance));
        // Up hint: +z, unless looking straight down/up, then +y.
        let up = if el.cos().abs() < 1e-9 {
            [0.0, 1.0, 0.0]
        } else {
            [0.0, 0.0, 1.0]
        };
        Camera::look_at(eye, target, up)
    }

    /// A copy with an orthographic projection of the given height.
    pub fn orthographic(mut self, height: f64) -> Camera {
        self.projection = Projection::Orthographic { height };
        self
    }

    /// Checks for finite values, a positive near < far, a sensible field of view and an up hint
    /// that is not parallel to the viewing direction.
    pub fn validate(&self) -> Result<Basis, CameraError> {
        let bad = |s: String| Err(CameraError::Invalid(s));
        let finite = |v: Vec3| v.iter().all(|c| c.is_finite());
        if !finite(self.eye) || !finite(self.target) || !finite(self.up) {
            return bad(format!(
                "non-finite position {:?} → {:?}",
                self.eye, self.target
            ));
        }
        if !(self.near > 0.0 && self.far > self.near && self.far.is_finite()) {
            return bad(format!(
                "clip distances near {} far {} need 0 < near < far",
                self.near, self.far
            ));
        }
        match self.projection {
            Projection::Perspective { fovy_degrees: f } if !(f > 0.0 && f < 180.0) => {
                return bad(format!("field of view {f}° must lie in (0, 180)"));
            }
            Projection::Orthographic { height: h } if !(h > 0.0 && h.is_finite()) => {
                return bad(format!("orthographic height {h} must be positive"));
            }
            _ => {}
        }
        self.basis().ok_or_else(|| {
            CameraError::Invalid(
                "eye equals target, or up is parallel to the view direction".into(),
            )
        })
    }

    /// The orthonormal frame, `None` when eye = target or up ∥ forward. Its `right` is
    /// `forward × up`, reversed for a [`mirror`](Camera::mirror)ed camera.
    pub fn basis(&self) -> Option<Basis> {
        let forward = normalize(sub(self.target, self.eye))?;
        let right = normalize(cross(forward, self.up))?;
        let up = cross(right, forward);
        let right = if self.mirror {
            scale(right, -1.0)
        } else {
            right
        };
        Some(Basis { right, up, forward })
    }

    /// Distance from eye to target.
    pub fn distance(&self) -> f64 {
        length(sub(self.target, self.eye))
    }

    /// The symmetric frustum for an image of the given aspect ratio (width / height), with the
    /// seed's formulas: half_y = near · tan(fovy / 2), half_x = aspect · half_y.
    pub fn frustum(&self, aspect: f64) -> Frustum {
        let (half_y, ortho) = match self.projection {
            Projection::Perspective { fovy_degrees } => {
                (self.near * (fovy_degrees.to_radians() * 0.5).tan(), false)
            }
            Projection::Orthographic { height } => (height * 0.5, true),
        };
        let half_x = aspect * half_y;
        Frustum {
            left: -half_x,
            right: half_x,
            bottom: -half_y,
            top: half_y,
            near: self.near,
            far: self.far,
            orthographic: ortho,
        }
    }

    /// One eye of a parallel-axis asymmetric stereo pair: the camera moved by ±separation/2 along
    /// its right vector (view direction unchanged) and the frustum window shifted so that the
    /// plane at `focal_distance` projects to the same place for both eyes. With zero separation
    /// this is exactly the mono camera and frustum.
    pub fn eye_view(&self, aspect: f64, eye: Eye, stereo: Stereo) -> (Camera, Frustum) {
        let mono = self.frustum(aspect);
        let half = 0.5 * stereo.eye_separation;
        if half == 0.0 {
            return (*self, mono);
        }
        let Some(b) = self.basis() else {
            return (*self, mono);
        };
        let sign = match eye {
            Eye::Left => -1.0,
            Eye::Right => 1.0,
        };
        let offset = scale(b.right, sign * half);
        let cam = Camera {
            eye: add(self.eye, offset),
            target: add(self.target, offset),
            ..*self
        };
        let shift = if mono.orthographic {
            half
        } else {
            half * mono.near / stereo.focal_distance.max(f64::MIN_POSITIVE)
        };
        // The left eye sits at −half, so the shared focal window is at +half in its frame.
        let s = -sign * shift;
        let f = Frustum {
            left: mono.left + s,
            right: mono.right + s,
            ..mono
        };
        (cam, f)
    }

    /// The ray through the near-plane window point at fractions (`fx` from the left, `fy` from the
    /// top) of `frustum`: `(origin, unit direction)`. Perspective rays start at the eye;
    /// orthographic rays start on the plane through the eye.
    pub fn ray(&self, basis: &Basis, frustum: &Frustum, fx: f64, fy: f64) -> (Vec3, Vec3) {
        let (o, d) = self.rays(basis, frustum, &[fx], &[fy]);
        (o.map(|v| v[0]), d.map(|v| v[0]))
    }

    /// [`Camera::ray`] of `N` window points at once, as lane arrays per axis: `(origins,
    /// directions)`, lane `l` the ray through (`fx[l]`, `fy[l]`). The one definition of a
    /// camera ray (`ray` is this with one lane): each lane performs the same IEEE operations
    /// in the same order, written lane by lane so that the compiler can vectorise them, so
    /// a packet's rays are bit-identical to single rays.
    #[inline]
    pub fn rays<const N: usize>(
        &self,
        basis: &Basis,
        frustum: &Frustum,
        fx: &[f64; N],
        fy: &[f64; N],
    ) -> ([[f64; N]; 3], [[f64; N]; 3]) {
        let (mut o, mut d) = ([[0.0; N]; 3], [[0.0; N]; 3]);
        let (r, u, f) = (basis.right, basis.up, basis.forward);
        for l in 0..N {
            let (wx, wy) = frustum.window_point(fx[l], fy[l]);
            let lateral = [
                r[0] * wx + u[0] * wy,
                r[1] * wx + u[1] * wy,
                r[2] * wx + u[2] * wy,
            ];
            if frustum.orthographic {
                for a in 0..3 {
                    o[a][l] = self.eye[a] + lateral[a];
                    d[a][l] = f[a];
                }
            } else {
                let v = [
                    lateral[0] + f[0] * frustum.near,
                    lateral[1] + f[1] * frustum.near,
                    lateral[2] + f[2] * frustum.near,
                ];
                // `normalize(v).unwrap_or(forward)`, as a choice per lane.
                let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                let unit = len.is_finite() && len > 0.0;
                let inv = 1.0 / len;
                for a in 0..3 {
                    o[a][l] = self.eye[a];
                    d[a][l] = if unit { v[a] * inv } else { f[a] };
                }
            }
        }
        (o, d)
    }

    /// Projects a world point to window fractions `(fx, fy)` of `frustum` and its view depth
    /// (distance along the view direction). `None` when the point is behind the near plane.
    pub fn project(&self, basis: &Basis, frustum: &Frustum, p: Vec3) -> Option<(f64, f64, f64)> {
        let d = sub(p, self.eye);
        let depth = dot(d, basis.forward);
        if depth < frustum.near {
            return None;
        }
        let (x, y) = (dot(d, basis.right), dot(d, basis.up));
        let (wx, wy) = if frustum.orthographic {
            (x, y)
        } else {
            (x * frustum.near / depth, y * frustum.near / depth)
        };
        let fx = (wx - frustum.left) / frustum.width();
        let fy = (frustum.top - wy) / frustum.height();
        Some((fx, fy, depth))
    }

    /// Virtual-trackball rotation about the target from a pointer drag between two points in
    /// normalized window coordinates (x right, y up, both in [−1, 1], centre 0). The eye orbits the
    /// target; the up vector turns with it.
    pub fn trackball_rotate(&mut self, from: [f64; 2], to: [f64; 2]) {
        if self.mirror {
            // The mirrored picture's drag is the plain picture's drag mirrored.
            let mut plain = Camera {
                mirror: false,
                ..*self
            };
            plain.trackball_rotate([-from[0], from[1]], [-to[0], to[1]]);
            (self.eye, self.up) = (plain.eye, plain.up);
            return;
        }
        let Some(b) = self.basis() else { return };
        let on_sphere = |p: [f64; 2]| -> Vec3 {
            let r2 = p[0] * p[0] + p[1] * p[1];
            // Sphere of radius 1 blended into a hyperbolic sheet outside (Bell's trackball).
            let z = if r2 <= 0.5 {
                (1.0 - r2).sqrt()
            } else {
                0.5 / r2.sqrt()
            };
            [p[0], p[1], z]
        };
        let (a, c) = (on_sphere(from), on_sphere(to));
        let axis_view = cross(a, c);
        let Some(axis_view) = normalize(axis_view) else {
            return;
        };
        let cos = (dot(a, c) / (length(a) * length(c))).clamp(-1.0, 1.0);
        let angle = cos.acos();
        // View-space axis (x right, y up, z towards the viewer) to world space. Dragging the
        // scene to the right turns it, so the camera turns the opposite way.
        let back = scale(b.forward, -1.0);
        let axis = add(
            add(scale(b.right, axis_view[0]), scale(b.up, axis_view[1])),
            scale(back, axis_view[2]),
        );
        let Some(axis) = normalize(axis) else { return };
        let rel = sub(self.eye, self.target);
        self.eye = add(self.target, rotate_about(rel, axis, -angle));
        self.up = rotate_about(b.up, axis, -angle);
    }

    /// Simple rotation: `dx` turns about the up vector, `dy` about the right vector (radians).
    pub fn orbit_by(&mut self, dx: f64, dy: f64) {
        if self.mirror {
            // Turning right in the mirrored picture is turning left in the plain one.
            let mut plain = Camera {
                mirror: false,
                ..*self
            };
            plain.orbit_by(-dx, dy);
            (self.eye, self.up) = (plain.eye, plain.up);
            return;
        }
        let Some(b) = self.basis() else { return };
        let rel = sub(self.eye, self.target);
        let rel = rotate_about(rel, b.up, -dx);
        let right = rotate_about(b.right, b.up, -dx);
        let rel = rotate_about(rel, right, -dy);
        let up = rotate_about(b.up, right, -dy);
        self.eye = add(self.target, rel);
        self.up = up;
    }

    /// Pans eye and target together by a pointer delta given as fractions of the window
    /// (x right, y up): the scene under the pointer follows it at the target's depth.
    pub fn pan(&mut self, dx: f64, dy: f64, aspect: f64) {
        let Some(b) = self.basis() else { return };
        let f = self.frustum(aspect);
        let depth_scale = if f.orthographic {
            1.0
        } else {
            self.distance() / f.near
        };
        let mv = add(
            scale(b.right, -dx * f.width() * depth_scale),
            scale(b.up, -dy * f.height() * depth_scale),
        );
        self.eye = add(self.eye, mv);
        self.target = add(self.target, mv);
    }

    /// Zooms by `factor` (> 1 brings the scene closer): perspective cameras dolly towards the
    /// target, orthographic ones shrink their view height.
    pub fn zoom(&mut self, factor: f64) {
        if !(factor > 0.0 && factor.is_finite()) {
            return;
        }
        match &mut self.projection {
            Projection::Orthographic { height } => *height /= factor,
            Projection::Perspective { .. } => {
                let rel = sub(self.eye, self.target);
                self.eye = add(self.target, scale(rel, 1.0 / factor));
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        Camera::look_at([0.0, -5.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    }

    /// A mirrored camera sees the mirror image of what the same camera sees: the ray through a
    /// window point is the plain camera's ray through the point mirrored left to right, a world
    /// point projects there, a drag to the right turns the scene to the right on screen, and
    /// the left eye of a stereo pair still sits on the left of the picture.
    #[test]
    fn a_mirrored_camera_sees_the_mirror_image() {
        let plain = cam();
        let mirrored = Camera {
            mirror: true,
            ..plain
        };
        let f = plain.frustum(1.5);
        let (bp, bm) = (plain.basis().unwrap(), mirrored.basis().unwrap());
        assert_eq!(bm.up, bp.up);
        assert_eq!(bm.forward, bp.forward);
        for (fx, fy) in [(0.1, 0.3), (0.5, 0.5), (0.93, 0.8)] {
            let (o, d) = mirrored.ray(&bm, &f, fx, fy);
            let (po, pd) = plain.ray(&bp, &f, 1.0 - fx, fy);
            assert!(length(sub(o, po)) < 1e-12 && length(sub(d, pd)) < 1e-12);
            let p = add(o, scale(d, 4.0));
            let (x, y, _) = mirrored.project(&bm, &f, p).unwrap();
            assert!((x - fx).abs() < 1e-12 && (y - fy).abs() < 1e-12);
        }
        // A point on the world's +x side (screen right of the plain camera, which looks along +y
        // with z up) is on the left of the mirrored picture.
        let (x, _, _) = mirrored.project(&bm, &f, [1.0, 0.0, 0.0]).unwrap();
        assert!(x < 0.5, "{x}");
        // Dragging right carries the point in front of the target to the right of the picture.
        let front = [0.0, -1.0, 0.0];
        let mut turned = mirrored;
        turned.trackball_rotate([0.0, 0.0], [0.3, 0.0]);
        let bt = turned.basis().unwrap();
        let (x, _, _) = turned.project(&bt, &f, front).unwrap();
        assert!(x > 0.5 + 1e-3, "{x}");
        // And so does turning by angles (the arrow keys), as for the plain camera; a tilt
        // moves the point as it does there.
        let (mut tp, mut tm) = (plain, mirrored);
        tp.orbit_by(0.2, 0.1);
        tm.orbit_by(0.2, 0.1);
        let xp = tp.project(&tp.basis().unwrap(), &f, front).unwrap();
        let xm = tm.project(&tm.basis().unwrap(), &f, front).unwrap();
        assert!((xp.0 - 0.5) * (xm.0 - 0.5) > 0.0, "{xp:?} {xm:?}");
        assert!((xp.1 - xm.1).abs() < 1e-12, "{xp:?} {xm:?}");
        // The left eye is on the picture's left: it sees a point at the target further right.
        let stereo = Stereo {
            eye_separation: 0.4,
            focal_distance: 5.0,
        };
        let (le, lf) = mirrored.eye_view(1.5, Eye::Left, stereo);
        let (re, rf) = mirrored.eye_view(1.5, Eye::Right, stereo);
        let near = [0.0, -2.0, 0.4];
        let lx = le.project(&le.basis().unwrap(), &lf, near).unwrap().0;
        let rx = re.project(&re.basis().unwrap(), &rf, near).unwrap().0;
        // A point in front of the focal plane has crossed disparity: the left eye sees it
        // further right than the right eye does.
        assert!(lx > rx + 1e-3, "{lx} {rx}");
    }

    #[test]
    fn seed_frustum_formula() {
        let c = cam();
        let f = c.frustum(4.0 / 3.0);
        let hy = c.near * (22.5f64).to_radians().tan();
        assert!((f.top - hy).abs() < 1e-15 && (f.bottom + hy).abs() < 1e-15);
        assert!((f.right - 4.0 / 3.0 * hy).abs() < 1e-15);
        let o = c.orthographic(10.0).frustum(2.0);
        assert!(o.orthographic && o.top == 5.0 && o.right == 10.0);
    }

    #[test]
    fn quadrant_tiles_partition_the_frustum_exactly() {
        let c = cam();
        let full = c.frustum(1024.0 / 768.0);
        let (w, h) = (1024u32, 768u32);
        let q = [
            PixelRect::new(0, 0, 512, 384),
            PixelRect::new(512, 0, 512, 384),
            PixelRect::new(0, 384, 512, 384),
            PixelRect::new(512, 384, 512, 384),
        ];
        let t: Vec<Frustum> = q.iter().map(|r| full.sub_tile(*r, w, h)).collect();
        // Outer edges equal the full frustum's; shared edges are bitwise equal.
        assert_eq!(t[0].left, full.left);
        assert_eq!(t[1].right, full.right);
        assert_eq!(t[0].top, full.top);
        assert_eq!(t[2].bottom, full.bottom);
        assert_eq!(t[0].right, t[1].left);
        assert_eq!(t[2].right, t[3].left);
        assert_eq!(t[0].bottom, t[2].top);
        assert_eq!(t[1].bottom, t[3].top);
        // Areas add up.
        let area: f64 = t.iter().map(|f| f.width() * f.height()).sum();
        assert!((area - full.width() * full.height()).abs() < 1e-18);
        // Uneven tiles (a 3 × 1 wall with odd widths) too.
        let cols = [
            PixelRect::new(0, 0, 333, 768),
            PixelRect::new(333, 0, 345, 768),
            PixelRect::new(678, 0, 346, 768),
        ];
        let s: Vec<Frustum> = cols.iter().map(|r| full.sub_tile(*r, w, h)).collect();
        assert_eq!(s[0].left, full.left);
        assert_eq!(s[0].right, s[1].left);
        assert_eq!(s[1].right, s[2].left);
        assert_eq!(s[2].right, full.right);
        // Scaled by the tile's extent, as seed §3.4.2 says.
        assert!((t[0].width() - full.width() * 0.5).abs() < 1e-15);
        // The same window point seen from the tile and from the full frustum agree.
        let (x1, y1) = t[3].window_point(0.25, 0.75);
        let (x2, y2) = full.window_point(0.5 + 0.125, 0.5 + 0.375);
        assert!((x1 - x2).abs() < 1e-15 && (y1 - y2).abs() < 1e-15);
    }

    /// Eight rays at once are the eight single rays, bit for bit, and each passes through its
    /// window point: perspective and orthographic, plain and mirrored.
    #[test]
    fn rays_in_lanes_are_the_single_rays() {
        let mut ortho = cam();
        ortho.projection = Projection::Orthographic { height: 3.0 };
        let mut mirrored = cam();
        mirrored.mirror = true;
        let fx: [f64; 8] = std::array::from_fn(|l| l as f64 / 7.0);
        let fy: [f64; 8] = std::array::from_fn(|l| 1.0 - (l as f64 * 0.37) % 1.0);
        for c in [cam(), ortho, mirrored] {
            let (b, f) = (c.basis().unwrap(), c.frustum(4.0 / 3.0));
            let (o, d) = c.rays(&b, &f, &fx, &fy);
            for l in 0..8 {
                let (so, sd) = c.ray(&b, &f, fx[l], fy[l]);
                assert_eq!(
                    [o[0][l], o[1][l], o[2][l]].map(f64::to_bits),
                    so.map(f64::to_bits)
                );
                assert_eq!(
                    [d[0][l], d[1][l], d[2][l]].map(f64::to_bits),
                    sd.map(f64::to_bits)
                );
                // Through the window point, at the near plane's depth along `forward`.
                let (wx, wy) = f.window_point(fx[l], fy[l]);
                let w = add(
                    add(scale(b.right, wx), scale(b.up, wy)),
                    add(c.eye, scale(b.forward, f.near)),
                );
                let t = f.near / dot(sd, b.forward);
                let hit = add(so, scale(sd, if f.orthographic { f.near } else { t }));
                assert!(length(sub(hit, w)) < 1e-12, "lane {l}: {hit:?} vs {w:?}");
            }
        }
    }

    #[test]
    fn zero_separation_stereo_is_mono() {
        let c = cam();
        let s = Stereo {
            eye_separation: 0.0,
            focal_distance: 5.0,
        };
        for eye in [Eye::Left, Eye::Right] {
            let (ce, fe) = c.eye_view(1.5, eye, s);
            assert_eq!(ce, c);
            assert_eq!(fe, c.frustum(1.5));
        }
    }

    #[test]
    fn stereo_eyes_agree_on_the_focal_plane() {
        let c = cam();
        let s = Stereo {
            eye_separation: 0.2,
            focal_distance: c.distance(),
        };
        let (cl, fl) = c.eye_view(1.0, Eye::Left, s);
        let (cr, fr) = c.eye_view(1.0, Eye::Right, s);
        let (bl, br) = (cl.basis().unwrap(), cr.basis().unwrap());
        // Parallel viewing directions.
        assert!(length(sub(bl.forward, br.forward)) < 1e-12);
        assert!((length(sub(cl.eye, cr.eye)) - 0.2).abs() < 1e-12);
        // The target (on the focal plane) projects to the same window point for both eyes.
        let pl = cl.project(&bl, &fl, c.target).unwrap();
        let pr = cr.project(&br, &fr, c.target).unwrap();
        assert!((pl.0 - pr.0).abs() < 1e-12 && (pl.1 - pr.1).abs() < 1e-12);
        assert!((pl.0 - 0.5).abs() < 1e-12);
        // A nearer point has crossed (negative) parallax: left eye sees it further right.
        let near = add(c.target, scale(bl.forward, -1.0));
        assert!(cl.project(&bl, &fl, near).unwrap().0 > cr.project(&br, &fr, near).unwrap().0);
    }

    #[test]
    fn ray_and_project_are_inverse() {
        let c = cam();
        let b = c.validate().unwrap();
        let f = c.frustum(1.3);
        let (o, d) = c.ray(&b, &f, 0.3, 0.8);
        let p = add(o, scale(d, 4.0));
        let (fx, fy, _) = c.project(&b, &f, p).unwrap();
        assert!((fx - 0.3).abs() < 1e-12 && (fy - 0.8).abs() < 1e-12);
        let oc = c.orthographic(3.0);
        let fo = oc.frustum(1.3);
        let (o, d) = oc.ray(&b, &fo, 0.1, 0.6);
        assert_eq!(d, b.forward);
        let (fx, fy, _) = oc.project(&b, &fo, add(o, scale(d, 2.0))).unwrap();
        assert!((fx - 0.1).abs() < 1e-12 && (fy - 0.6).abs() < 1e-12);
        // Centre ray hits the target.
        let (o, d) = c.ray(&b, &f, 0.5, 0.5);
        assert!(length(cross(d, sub(c.target, o))) < 1e-12);
    }

    #[test]
    fn trackball_pan_zoom() {
        let mut c = cam();
        let d0 = c.distance();
        c.trackball_rotate([0.0, 0.0], [0.3, 0.1]);
        assert!(
            (c.distance() - d0).abs() < 1e-9,
            "rotation keeps the distance"
        );
        assert!(c.validate().is_ok());
        // Dragging right moves the eye to the left (scene turns right).
        let b0 = cam().basis().unwrap();
        assert!(dot(sub(c.eye, cam().eye), b0.right) < 0.0);
        let mut p = cam();
        p.pan(0.1, 0.0, 1.0);
        assert_eq!(sub(p.eye, cam().eye), sub(p.target, cam().target));
        let mut z = cam();
        z.zoom(2.0);
        assert!((z.distance() - d0 / 2.0).abs() < 1e-12);
        let mut o = cam().orthographic(4.0);
        o.zoom(2.0);
        assert_eq!(o.projection, Projection::Orthographic { height: 2.0 });
        let mut q = cam();
        q.orbit_by(0.5, 0.2);
        assert!((q.distance() - d0).abs() < 1e-9);
    }

    #[test]
    fn bad_cameras_are_refused() {
        let mut c = cam();
        c.target = c.eye;
        assert!(c.validate().is_err());
        let mut c = cam();
        c.up = [0.0, 5.0, -1.0];
        assert!(c.validate().is_err());
        let mut c = cam();
        c.projection = Projection::Perspective {
            fovy_degrees: 180.0,
        };
        assert!(c.validate().is_err());
        let mut c = cam();
        c.eye[0] = f64::NAN;
        assert!(c.validate().is_err());
        let o = Camera::orbit([0.0; 3], 2.0, 30.0, 20.0);
        assert!((o.distance() - 2.0).abs() < 1e-12 && o.validate().is_ok());
        assert!(Camera::orbit([0.0; 3], 2.0, 0.0, 90.0).validate().is_ok());
    }
}
