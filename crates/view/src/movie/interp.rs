//! Interpolation between keyframes: the scene state at any time of a [`Movie`].
//!
//! Between two keyframes at fraction `u` in [0, 1):
//! - the camera moves on an orbit about its look-at point: the orientation (right, up, view
//!   direction) is the spherical interpolation (slerp, the shorter way round) of the two
//!   orientations, the target and the distance to it are interpolated linearly, and the eye is
//!   placed back along the interpolated view direction — so a turn about the object keeps its
//!   distance instead of cutting through it. Keyframes more than 180° apart turn the short way:
//!   put a keyframe every 90° or so for a full turn. Field of view (or orthographic height),
//!   near and far are linear; a change between perspective and orthographic is a step;
//! - the lens's centre and size are linear (rounded to voxels, kept inside the volume); a lens
//!   that appears or disappears is a step;
//! - the transfer function is interpolated field by field (domain, gradient range, each control
//!   point's value and colour, each widget's value and gradient ranges, colour and opacity)
//!   when the two have the same number of points and of widgets with the same opacity profiles;
//!   otherwise it is a step;
//! - clip planes (points linear, normals normalised-linear) when both keyframes have the same
//!   number, else a step; the cut-face opacity is linear;
//! - the slice point is linear, rounded; the isosurface value is linear when both keyframes
//!   are isosurfaces; the time step is linear, rounded to the nearest step;
//! - everything discrete (mode, shading, lens on or off, levels, showing the slices in 3D) is
//!   a step: the earlier keyframe's value holds until the later keyframe's time.

use super::keys::Movie;
use voltile_core::Region;
use voltile_core::camera::{Camera, Projection, Vec3, add, cross, length, scale};
use voltile_core::tf::TransferFunction;
use voltile_protocol::{ClipPlane, RenderMode, SceneState, SlicePositions};

/// A keyframe resolved: its time in seconds and the whole scene state there.
#[derive(Debug, Clone, PartialEq)]
pub struct Key {
    pub time: f64,
    pub state: SceneState,
}

impl Movie {
    /// Frames of the movie at `fps`: the duration times the rate, rounded, at least one.
    pub fn frame_count(&self, fps: f64) -> u64 {
        ((self.duration * fps).round() as u64).max(1)
    }

    /// The time of frame `i` at `fps`, seconds: `i / fps` (frame 0 shows the start).
    pub fn frame_time(i: u64, fps: f64) -> f64 {
        i as f64 / fps
    }

    /// The scene state at `seconds`: the first keyframe's before it, the last one's after it,
    /// and in between the interpolation of the two keyframes around it.
    pub fn state_at(&self, seconds: f64) -> SceneState {
        // A movie has at least one keyframe ([`Movie::new`]).
        let keys = self.keys();
        match keys.iter().position(|k| k.time > seconds) {
            Some(0) => keys[0].state.clone(),
            None => keys[keys.len() - 1].state.clone(),
            Some(j) => {
                let (a, b) = (&keys[j - 1], &keys[j]);
                let u = ((seconds - a.time) / (b.time - a.time)).clamp(0.0, 1.0);
                interpolate(&a.state, &b.state, u)
            }
        }
    }
}

fn lerp(a: f64, b: f64, u: f64) -> f64 {
    a + (b - a) * u
}

fn lerp32(a: f32, b: f32, u: f64) -> f32 {
    (a as f64 + (b as f64 - a as f64) * u) as f32
}

fn lerp3(a: Vec3, b: Vec3, u: f64) -> Vec3 {
    std::array::from_fn(|i| lerp(a[i], b[i], u))
}

/// The state between `a` (at `u` = 0) and `b` (at `u` = 1), as the module describes.
pub fn interpolate(a: &SceneState, b: &SceneState, u: f64) -> SceneState {
    let mut s = a.clone();
    if u <= 0.0 {
        return s;
    }
    s.camera = interpolate_camera(&a.camera, &b.camera, u);
    s.lens = match (a.lens, b.lens) {
        (Some(la), Some(lb)) => Some(interpolate_lens(la, lb, u, a.dims.to_array())),
        _ => a.lens,
    };
    s.tf = interpolate_tf(&a.tf, &b.tf, u);
    if a.clip_planes.len() == b.clip_planes.len() {
        s.clip_planes = a
            .clip_planes
            .iter()
            .zip(&b.clip_planes)
            .map(|(pa, pb)| ClipPlane {
                point: lerp3(pa.point, pb.point, u),
                normal: nlerp(pa.normal, pb.normal, u),
            })
            .collect();
    }
    s.cut_face_opacity = lerp32(a.cut_face_opacity, b.cut_face_opacity, u).clamp(0.0, 1.0);
    let d = a.dims.to_array();
    let slice = |pa: u64, pb: u64, dim: u64| -> u64 {
        (lerp(pa as f64, pb as f64, u).round().max(0.0) as u64).min(dim.saturating_sub(1))
    };
    s.slices = SlicePositions {
        x: slice(a.slices.x, b.slices.x, d[0]),
        y: slice(a.slices.y, b.slices.y, d[1]),
        z: slice(a.slices.z, b.slices.z, d[2]),
        show_in_3d: a.slices.show_in_3d,
    };
    if let (RenderMode::Isosurface { value: va }, RenderMode::Isosurface { value: vb }) =
        (a.mode, b.mode)
    {
        s.mode = RenderMode::Isosurface {
            value: lerp(va, vb, u),
        };
    }
    s.t = (lerp(a.t as f64, b.t as f64, u).round().max(0.0) as u64)
        .min(a.time_steps.saturating_sub(1));
    s
}

/// Normalised linear interpolation of two directions; `a` where they cancel out.
fn nlerp(a: Vec3, b: Vec3, u: f64) -> Vec3 {
    let (la, lb) = (length(a), length(b));
    if !(la > 0.0 && lb > 0.0) {
        return a;
    }
    let v = lerp3(scale(a, 1.0 / la), scale(b, 1.0 / lb), u);
    let l = length(v);
    if l > 1e-9 { scale(v, la / l) } else { a }
}

/// A rotation as a unit quaternion (w, x, y, z).
#[derive(Debug, Clone, Copy)]
struct Quat([f64; 4]);

impl Quat {
    /// The rotation taking x, y, z to the orthonormal right-handed `cols`.
    fn from_columns(c: [Vec3; 3]) -> Quat {
        // m[row][col]
        let m = |r: usize, k: usize| c[k][r];
        let trace = m(0, 0) + m(1, 1) + m(2, 2);
        let q = if trace > 0.0 {
            let s = (trace + 1.0).sqrt() * 2.0;
            [
                0.25 * s,
                (m(2, 1) - m(1, 2)) / s,
                (m(0, 2) - m(2, 0)) / s,
                (m(1, 0) - m(0, 1)) / s,
            ]
        } else if m(0, 0) > m(1, 1) && m(0, 0) > m(2, 2) {
            let s = (1.0 + m(0, 0) - m(1, 1) - m(2, 2)).sqrt() * 2.0;
            [
                (m(2, 1) - m(1, 2)) / s,
                0.25 * s,
                (m(0, 1) + m(1, 0)) / s,
                (m(0, 2) + m(2, 0)) / s,
            ]
        } else if m(1, 1) > m(2, 2) {
            let s = (1.0 + m(1, 1) - m(0, 0) - m(2, 2)).sqrt() * 2.0;
            [
                (m(0, 2) - m(2, 0)) / s,
                (m(0, 1) + m(1, 0)) / s,
                0.25 * s,
                (m(1, 2) + m(2, 1)) / s,
            ]
        } else {
            let s = (1.0 + m(2, 2) - m(0, 0) - m(1, 1)).sqrt() * 2.0;
            [
                (m(1, 0) - m(0, 1)) / s,
                (m(0, 2) + m(2, 0)) / s,
                (m(1, 2) + m(2, 1)) / s,
                0.25 * s,
            ]
        };
        Quat(q).normalized()
    }

    fn normalized(self) -> Quat {
        let l = self.0.iter().map(|v| v * v).sum::<f64>().sqrt();
        Quat(self.0.map(|v| v / l))
    }

    /// Spherical interpolation, the shorter way round.
    fn slerp(self, other: Quat, u: f64) -> Quat {
        let mut b = other.0;
        let mut d: f64 = (0..4).map(|i| self.0[i] * b[i]).sum();
        if d < 0.0 {
            b = b.map(|v| -v);
            d = -d;
        }
        if d > 0.9995 {
            return Quat(std::array::from_fn(|i| lerp(self.0[i], b[i], u))).normalized();
        }
        let theta = d.clamp(-1.0, 1.0).acos();
        let (wa, wb) = (
            ((1.0 - u) * theta).sin() / theta.sin(),
            (u * theta).sin() / theta.sin(),
        );
        Quat(std::array::from_fn(|i| wa * self.0[i] + wb * b[i])).normalized()
    }

    /// `v` rotated.
    fn rotate(self, v: Vec3) -> Vec3 {
        let [w, x, y, z] = self.0;
        let q = [x, y, z];
        // v + 2w (q × v) + 2 q × (q × v)
        let t = scale(cross(q, v), 2.0);
        add(add(v, scale(t, w)), cross(q, t))
    }
}

/// The camera between `a` and `b`: an orbit about the interpolated look-at point (see the
/// module). A camera without a frame (eye on its target) steps.
pub fn interpolate_camera(a: &Camera, b: &Camera, u: f64) -> Camera {
    // The rotations between the plain (right-handed) frames; the result is mirrored as `a` is
    // (the scene's dataset decides that, so both keys agree).
    let plain = |c: &Camera| {
        Camera {
            mirror: false,
            ..*c
        }
        .basis()
    };
    let (Some(ba), Some(bb)) = (plain(a), plain(b)) else {
        return *a;
    };
    let qa = Quat::from_columns([ba.right, ba.up, scale(ba.forward, -1.0)]);
    let qb = Quat::from_columns([bb.right, bb.up, scale(bb.forward, -1.0)]);
    let q = qa.slerp(qb, u);
    let back = q.rotate([0.0, 0.0, 1.0]);
    let up = q.rotate([0.0, 1.0, 0.0]);
    let target = lerp3(a.target, b.target, u);
    let distance = lerp(a.distance(), b.distance(), u);
    let projection = match (a.projection, b.projection) {
        (
            Projection::Perspective { fovy_degrees: fa },
            Projection::Perspective { fovy_degrees: fb },
        ) => Projection::Perspective {
            fovy_degrees: lerp(fa, fb, u),
        },
        (Projection::Orthographic { height: ha }, Projection::Orthographic { height: hb }) => {
            Projection::Orthographic {
                height: lerp(ha, hb, u),
            }
        }
        (p, _) => p,
    };
    Camera {
        eye: add(target, scale(back, distance)),
        target,
        up,
        projection,
        near: lerp(a.near, b.near, u),
        far: lerp(a.far, b.far, u),
        mirror: a.mirror,
    }
}

/// The lens between two boxes: centre and size linear, rounded, inside `dims`.
fn interpolate_lens(a: Region, b: Region, u: f64, dims: [u64; 3]) -> Region {
    let mut r = a;
    for (ax, &dim) in dims.iter().enumerate() {
        let centre = lerp(
            (a.min[ax] + a.max[ax]) as f64 / 2.0,
            (b.min[ax] + b.max[ax]) as f64 / 2.0,
            u,
        );
        let size = lerp(
            (a.max[ax] - a.min[ax]) as f64,
            (b.max[ax] - b.min[ax]) as f64,
            u,
        );
        let d = dim.max(1);
        let size = (size.round().max(1.0) as u64).min(d);
        let lo = ((centre - size as f64 / 2.0).round().max(0.0) as u64).min(d - size);
        r.min[ax] = lo;
        r.max[ax] = lo + size;
    }
    r
}

/// Whether two transfer functions interpolate field by field: the same number of control
/// points, the same number of widgets with the same opacity profiles.
pub fn tf_matches(a: &TransferFunction, b: &TransferFunction) -> bool {
    a.points.len() == b.points.len()
        && a.widgets.len() == b.widgets.len()
        && a.widgets
            .iter()
            .zip(&b.widgets)
            .all(|(wa, wb)| wa.profile == wb.profile)
}

/// The transfer function between `a` and `b` (field by field when they match, else `a`).
pub fn interpolate_tf(a: &TransferFunction, b: &TransferFunction, u: f64) -> TransferFunction {
    if a == b || !tf_matches(a, b) {
        return a.clone();
    }
    let mut t = a.clone();
    t.domain = [
        lerp(a.domain[0], b.domain[0], u),
        lerp(a.domain[1], b.domain[1], u),
    ];
    t.gradient_max = lerp(a.gradient_max, b.gradient_max, u);
    for (p, pb) in t.points.iter_mut().zip(&b.points) {
        p.value = lerp(p.value, pb.value, u);
        p.rgba = std::array::from_fn(|i| lerp32(p.rgba[i], pb.rgba[i], u));
    }
    for (w, wb) in t.widgets.iter_mut().zip(&b.widgets) {
        w.value_range = std::array::from_fn(|i| lerp(w.value_range[i], wb.value_range[i], u));
        w.gradient_range =
            std::array::from_fn(|i| lerp(w.gradient_range[i], wb.gradient_range[i], u));
        w.color = std::array::from_fn(|i| lerp32(w.color[i], wb.color[i], u));
        w.opacity = lerp32(w.opacity, wb.opacity, u);
    }
    t
}
