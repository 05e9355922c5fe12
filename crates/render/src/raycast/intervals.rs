//! Intervals: where along a world ray each volume is marched. Ray–box slab tests, the clip
//! planes and crop box, the context / lens / context segments ([`Segs`]) ended at the first
//! slice plane in view, the face a clipped ray enters through, and the part of a segment inside
//! the busy cells' box.

use super::classify::Prep;
use super::frame::FramePrep;
use voltile_core::camera::{Vec3, dot};

/// A per-ray segment: which volume, `[t0, t1)`.
#[derive(Clone, Copy)]
pub(super) struct Segment {
    pub vol: usize,
    pub t0: f64,
    pub t1: f64,
}

/// Up to three segments, without allocating.
#[derive(Default)]
pub(super) struct Segs {
    s: [Option<Segment>; 3],
    n: usize,
}

impl Segs {
    fn push(&mut self, g: Segment) {
        if self.n < 3 {
            self.s[self.n] = Some(g);
            self.n += 1;
        }
    }
    fn len(&self) -> usize {
        self.n
    }
    fn is_empty(&self) -> bool {
        self.n == 0
    }
    pub(super) fn iter(&self) -> impl Iterator<Item = &Segment> {
        self.s[..self.n].iter().flatten()
    }
    fn iter_mut(&mut self) -> impl Iterator<Item = &mut Segment> {
        self.s[..self.n].iter_mut().flatten()
    }
    fn retain(&mut self, f: impl Fn(&Segment) -> bool) {
        let mut out = Segs::default();
        for g in self.iter() {
            if f(g) {
                out.push(*g);
            }
        }
        *self = out;
    }
}

impl std::ops::Index<usize> for Segs {
    type Output = Segment;
    fn index(&self, i: usize) -> &Segment {
        self.s[i].as_ref().unwrap_or(&EMPTY_SEGMENT)
    }
}

const EMPTY_SEGMENT: Segment = Segment {
    vol: 0,
    t0: 0.0,
    t1: 0.0,
};

/// Ray–box slab test: `(t_enter, t_exit)` or `None`.
#[inline]
fn ray_box(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3) -> Option<(f64, f64)> {
    ray_box_axis(o, d, lo, hi).map(|(t0, t1, _)| (t0, t1))
}

/// [`ray_box`] with the reciprocals `inv` of the direction's components given (the same
/// operations).
#[inline(always)]
pub(super) fn ray_box_inv(o: Vec3, d: Vec3, inv: Vec3, lo: Vec3, hi: Vec3) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for a in 0..3 {
        if d[a] == 0.0 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
        } else {
            let (mut ta, mut tb) = ((lo[a] - o[a]) * inv[a], (hi[a] - o[a]) * inv[a]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            if ta > t0 {
                t0 = ta;
            }
            t1 = t1.min(tb);
        }
    }
    (t0 < t1).then_some((t0, t1))
}

/// [`ray_box`] plus the axis of the entry face (3 when the ray starts inside every slab).
fn ray_box_axis(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3) -> Option<(f64, f64, usize)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut axis = 3;
    for a in 0..3 {
        if d[a] == 0.0 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
        } else {
            let inv = 1.0 / d[a];
            let (mut ta, mut tb) = ((lo[a] - o[a]) * inv, (hi[a] - o[a]) * inv);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            if ta > t0 {
                t0 = ta;
                axis = a;
            }
            t1 = t1.min(tb);
        }
    }
    (t0 < t1).then_some((t0, t1, axis))
}

/// A ray's segments and what the marching loops need to know about its ends.
pub(super) struct RaySegs {
    pub segs: Segs,
    /// Where the first segment starts.
    pub first: f64,
    /// Whether the ray enters through a clip plane or the crop box.
    pub cut: bool,
    /// The first slice plane shown in the view that the ray meets (the segments end there).
    pub slice_t: Option<f64>,
    /// The near plane's distance along the ray.
    pub tmin: f64,
}

/// The part `[t0, t1)` of a composite segment inside the volume's busy cells' box (only that
/// part can contribute), or `None`.
pub(super) fn busy_range(p: &Prep<'_>, o: Vec3, d: Vec3, seg: &Segment) -> Option<(f32, f32)> {
    let (b0, b1) = p.busy_box.and_then(|(lo, hi)| ray_box(o, d, lo, hi))?;
    let (t0, t1) = (seg.t0.max(b0) as f32, seg.t1.min(b1) as f32);
    (t0 < t1).then_some((t0, t1))
}

impl FramePrep<'_> {
    /// The near plane's distance along a ray of direction `d` from the eye (0 for an
    /// orthographic camera, whose rays start on the near plane).
    pub(super) fn near_t(&self, d: Vec3) -> f64 {
        if self.view.frustum.orthographic {
            0.0
        } else {
            self.view.frustum.near / dot(d, self.basis.forward).max(1e-12)
        }
    }

    /// The clipped interval of a ray against a box, clip planes and crop box: `(t0, t1,
    /// entered_through_a_cut)`.
    fn interval(
        &self,
        o: Vec3,
        d: Vec3,
        lo: Vec3,
        hi: Vec3,
        tmin: f64,
    ) -> Option<(f64, f64, bool)> {
        let s = &self.scene.settings;
        let (b0, b1) = ray_box(o, d, lo, hi)?;
        let entry = b0.max(tmin);
        let (mut t0, mut t1) = (entry, b1);
        if let Some((clo, chi)) = s.crop {
            let (c0, c1) = ray_box(o, d, clo, chi)?;
            t0 = t0.max(c0);
            t1 = t1.min(c1);
        }
        for c in &s.clip_planes {
            // Keep dot(o + t d − p, n) ≥ 0.
            let n = c.normal;
            let a = dot(voltile_core::camera::sub(o, c.point), n);
            let b = dot(d, n);
            if b == 0.0 {
                if a < 0.0 {
                    return None;
                }
            } else {
                let tc = -a / b;
                if b > 0.0 {
                    t0 = t0.max(tc);
                } else {
                    t1 = t1.min(tc);
                }
            }
        }
        (t0 < t1).then_some((t0, t1, t0 > entry))
    }

    /// The normal of the face through which a ray enters the clipped part of a box at `t0`
    /// (as [`Self::interval`] computes it): the clip plane, crop-box face or box face that sets
    /// `t0`, or the view direction when the ray starts inside (camera inside, near plane).
    pub(super) fn entry_normal(&self, o: Vec3, d: Vec3, lo: Vec3, hi: Vec3, tmin: f64) -> Vec3 {
        let s = &self.scene.settings;
        let axis_normal = |a: usize| {
            let mut n = [0.0; 3];
            if a < 3 {
                n[a] = 1.0;
                n
            } else {
                self.basis.forward
            }
        };
        let (mut t0, mut n) = match ray_box_axis(o, d, lo, hi) {
            Some((b0, _, a)) if b0 > tmin => (b0, axis_normal(a)),
            _ => (tmin, self.basis.forward),
        };
        if let Some((clo, chi)) = s.crop
            && let Some((c0, _, a)) = ray_box_axis(o, d, clo, chi)
            && c0 > t0
        {
            (t0, n) = (c0, axis_normal(a));
        }
        for c in &s.clip_planes {
            let b = dot(d, c.normal);
            if b > 0.0 {
                let tc = -dot(voltile_core::camera::sub(o, c.point), c.normal) / b;
                if tc > t0 {
                    (t0, n) = (tc, c.normal);
                }
            }
        }
        n
    }

    /// The ray's segments through the context and the lens, clipped, and ended at the first
    /// slice plane shown in the view; `None` when the ray misses both volumes. `lead`: how far
    /// the ray's origin lies before the eye's (its jitter), moving the near plane as far along.
    pub(super) fn ray_segments(&self, o: Vec3, d: Vec3, lead: f64) -> Option<RaySegs> {
        let s = &self.scene.settings;
        let tmin = self.near_t(d) + lead;
        let ctx = &self.preps[0];
        let ci = match &self.brick {
            None => {
                let (clo, chi) = ctx.vol.bounds();
                self.interval(o, d, clo, chi, tmin)
            }
            // A brick: the whole volume's interval, as the single-process render has it, cut
            // to the samples inside the brick.
            Some(b) => {
                let (vlo, vhi) = b.volume_box;
                self.interval(o, d, vlo, vhi, tmin)
                    .and_then(|(c0, c1, cut)| {
                        let (w0, w1) = b.window(o, d, ctx.dt as f64)?;
                        let (t0, t1) = (c0.max(w0), c1.min(w1));
                        (t0 < t1).then_some((t0, t1, cut))
                    })
            }
        };
        let li = self.preps.get(1).and_then(|l| {
            let (lo, hi) = l.vol.bounds();
            self.interval(o, d, lo, hi, tmin)
        });
        let mut segs = Segs::default();
        match (ci, li) {
            (Some((c0, c1, _)), Some((l0, l1, _))) => {
                if c0 < l0.min(c1) {
                    segs.push(Segment {
                        vol: 0,
                        t0: c0,
                        t1: l0.min(c1),
                    });
                }
                segs.push(Segment {
                    vol: 1,
                    t0: l0,
                    t1: l1,
                });
                if l1.max(c0) < c1 {
                    segs.push(Segment {
                        vol: 0,
                        t0: l1.max(c0),
                        t1: c1,
                    });
                }
            }
            (Some((c0, c1, _)), None) => segs.push(Segment {
                vol: 0,
                t0: c0,
                t1: c1,
            }),
            (None, Some((l0, l1, _))) => segs.push(Segment {
                vol: 1,
                t0: l0,
                t1: l1,
            }),
            (None, None) => {}
        }
        if segs.is_empty() {
            return None;
        }
        let first = segs[0].t0;
        let cut = match (ci, li) {
            (Some(c), Some(l)) => {
                if l.0 <= c.0 {
                    l.2
                } else {
                    c.2
                }
            }
            (Some(c), None) => c.2,
            (None, Some(l)) => l.2,
            (None, None) => false,
        };
        // Slice planes shown in the view: the first one hit ends the ray.
        let hull1 = segs[segs.len() - 1].t1;
        let mut slice_t: Option<f64> = None;
        for &(axis, pos) in &s.slices_in_view {
            let a = axis.index();
            if d[a] != 0.0 {
                let t = (pos - o[a]) / d[a];
                if t >= first && t < hull1 && slice_t.is_none_or(|x| t < x) {
                    slice_t = Some(t);
                }
            }
        }
        if let Some(ts) = slice_t {
            segs.retain(|g| g.t0 < ts);
            for g in segs.iter_mut() {
                g.t1 = g.t1.min(ts);
            }
        }
        Some(RaySegs {
            segs,
            first,
            cut,
            slice_t,
            tmin,
        })
    }
}
