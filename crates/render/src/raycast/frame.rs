//! Frame preparation and the single-ray cast. [`FramePrep::new`] validates the scene (clip
//! planes, quality, isovalue, transfer function, camera, sample-index range) and prepares each
//! volume; it projects the volumes' boxes to the pixels that can see anything
//! ([`FramePrep::screen_bounds`]) and casts one world ray through all layers below
//! ([`FramePrep::cast`]: segments, then the composite / MIP / isosurface integrator, cut faces,
//! slice planes). [`finish_pixel`] puts a ray's colour over the background.

use super::classify::{Prep, prepare};
use super::integrate::{Iso, Mip, ShadeRay, iso_refine, run_composite};
use super::intervals::{RaySegs, busy_range};
use super::packet;
use super::traverse::{VoxRay, clamp3, traverse};
use crate::RenderError;
use crate::scene::{Light, RenderMode, Scene, View};
use crate::volume::{Grid, SampleValue, VolumeData};
use voltile_core::camera::{Basis, Vec3, length, sub};

/// Everything prepared for one frame.
pub(crate) struct FramePrep<'a> {
    pub preps: Vec<Prep<'a>>,
    /// Rays go in packets of eight where they can (composite, MIP and isosurface), with this
    /// build (`None`: one by one; AVX2 missing or switched off).
    pub simd: Option<packet::Isa>,
    pub scene: &'a Scene<'a>,
    pub view: View,
    pub basis: Basis,
    /// Jittered ray starts (the settings' `jitter`), see [`FramePrep::pixel_ray`].
    pub jitter: bool,
    /// A brick of a sort-last render: which samples of each ray are this brick's.
    pub brick: Option<BrickClip>,
}

/// The world rays of `N` pixels ([`FramePrep::pixel_rays`]): origins and unit directions per
/// axis and lane, and each lane's `lead` (its jitter).
#[derive(Clone, Copy)]
pub(crate) struct LaneRays<const N: usize> {
    pub o: [[f64; N]; 3],
    pub d: [[f64; N]; 3],
    pub lead: [f64; N],
}

/// What a brick of a sort-last (data-parallel) render changes in a frame ([`crate::brick`]):
/// rays are clipped against the whole volume's box (as the single-process render clips them,
/// so each ray has the same samples), and each ray keeps only the samples whose index falls in
/// its window through the brick's own box ([`BrickClip::window`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct BrickClip {
    /// The whole volume's world box, in place of the brick volume's.
    pub volume_box: (Vec3, Vec3),
    /// The brick's own box (ghost layer excluded); a face on the volume's boundary lies at
    /// infinity, so that the bricks' boxes tile all of space.
    pub lo: Vec3,
    pub hi: Vec3,
}

impl BrickClip {
    /// The part of a ray (origin `o`, direction `d`, samples at `t = k·dt`) that this brick
    /// marches, as `[t0, t1)` halfway between samples: the sample indices `k` of the points
    /// inside the brick's box. Per axis, the planes between bricks give sample indices by one
    /// formula (`ceil(t / dt)` of the plane's crossing), the same number for the bricks on
    /// both sides, so the bricks' index ranges partition every ray's samples exactly: no
    /// sample is taken twice or lost at a face, whatever the rounding. `None`: no sample.
    pub fn window(&self, o: Vec3, d: Vec3, dt: f64) -> Option<(f64, f64)> {
        let (mut k0, mut k1) = (f64::NEG_INFINITY, f64::INFINITY);
        for a in 0..3 {
            let (lo, hi) = (self.lo[a], self.hi[a]);
            if d[a] == 0.0 {
                // Parallel to the planes: in exactly one brick along this axis (half-open).
                if !(o[a] >= lo && o[a] < hi) {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d[a];
            let (ta, tb) = ((lo - o[a]) * inv, (hi - o[a]) * inv);
            let (enter, leave) = if d[a] > 0.0 { (ta, tb) } else { (tb, ta) };
            k0 = k0.max((enter / dt).ceil());
            k1 = k1.min((leave / dt).ceil());
        }
        (k0 < k1).then_some(((k0 - 0.5) * dt, (k1 - 0.5) * dt))
    }
}

/// How a frame's pixels are written: four values per pixel.
pub(crate) trait PixelOut: Copy + Default + Send + Sync {
    /// Writes a ray's premultiplied colour `c` (background `bg`) into `px` (four values).
    fn put(px: &mut [Self], c: [f32; 4], bg: [f32; 4]);
}

/// RGBA8 over the background ([`finish_pixel`]): frames.
impl PixelOut for u8 {
    #[inline]
    fn put(px: &mut [u8], c: [f32; 4], bg: [f32; 4]) {
        px.copy_from_slice(&finish_pixel(c, bg));
    }
}

/// Premultiplied RGBA as the ray ended, no background: bricks, composited later.
impl PixelOut for f32 {
    #[inline]
    fn put(px: &mut [f32], c: [f32; 4], _bg: [f32; 4]) {
        px.copy_from_slice(&c);
    }
}

/// Result of casting one ray.
pub(crate) struct RayResult {
    /// Premultiplied RGBA, before the background.
    pub rgba: [f32; 4],
    pub samples: u64,
    /// (volume index, world t) of the probe / isosurface hit / MIP maximum.
    pub hit: Option<(usize, f64)>,
}

macro_rules! with_grid {
    ($prep:expr, $g:ident => $body:expr) => {
        match $prep.vol.data() {
            VolumeData::U8(d) => {
                let $g = $prep.vol.grid(d);
                $body
            }
            VolumeData::U16(d) => {
                let $g = $prep.vol.grid(d);
                $body
            }
            VolumeData::I16(d) => {
                let $g = $prep.vol.grid(d);
                $body
            }
            VolumeData::F32(d) => {
                let $g = $prep.vol.grid(d);
                $body
            }
        }
    };
}

impl<'a> FramePrep<'a> {
    pub fn new(scene: &'a Scene<'a>, view: &View) -> Result<FramePrep<'a>, RenderError> {
        let s = &scene.settings;
        if s.clip_planes.len() > 6 {
            return Err(RenderError::Invalid(format!(
                "{} clip planes given, at most 6",
                s.clip_planes.len()
            )));
        }
        for (i, c) in s.clip_planes.iter().enumerate() {
            if voltile_core::camera::normalize(c.normal).is_none()
                || c.point.iter().any(|v| !v.is_finite())
            {
                return Err(RenderError::Invalid(format!(
                    "clip plane {i} needs a finite point and a non-zero normal"
                )));
            }
        }
        let q = s.quality;
        if !(q.image_scale > 0.0
            && q.image_scale <= 1.0
            && q.samples_per_voxel > 0.0
            && q.samples_per_voxel <= 64.0)
        {
            return Err(RenderError::Invalid(format!(
                "quality: image scale {} must lie in (0, 1], samples per voxel {} in (0, 64]",
                q.image_scale, q.samples_per_voxel
            )));
        }
        if let RenderMode::Isosurface { value } = s.mode
            && !value.is_finite()
        {
            return Err(RenderError::Invalid(format!(
                "isovalue {value} is not finite"
            )));
        }
        let mut tf = s.tf.clone();
        tf.validate()?;
        let basis = view.camera.validate()?;
        let unit = s
            .opacity_unit_length
            .filter(|u| *u > 0.0 && u.is_finite())
            .unwrap_or(scene.context.min_spacing());
        let mut preps = vec![prepare(scene.context, scene, unit)];
        if let Some(l) = scene.lens {
            preps.push(prepare(l, scene, unit));
        }
        // Samples sit at t = k·dt along a ray from the eye (or its near-plane point) with k
        // counted in f32, exact only below 2²⁴: a camera so far away that the volume's far
        // corner lies beyond that would step at one k for ever.
        for p in &preps {
            let (lo, hi) = p.vol.bounds();
            let far = (0..8)
                .map(|c: usize| {
                    let q: Vec3 =
                        std::array::from_fn(|a| if c >> a & 1 == 0 { lo[a] } else { hi[a] });
                    length(sub(q, view.camera.eye))
                })
                .fold(0.0f64, f64::max);
            let most = packet::MAX_K as f64 * p.dt as f64;
            if !(far < most) {
                return Err(RenderError::Invalid(format!(
                    "camera {far:.4e} from the volume's far corner: at most {most:.4e} at a \
                     sample distance of {}",
                    p.dt
                )));
            }
        }
        Ok(FramePrep {
            preps,
            simd: packet::detect(),
            scene,
            view: *view,
            basis,
            jitter: s.jitter,
            brick: None,
        })
    }

    /// Inclusive full-image pixel bounds `(x0, y0, x1, y1)` of the projection of every volume
    /// box (one pixel of margin); the whole image when a box reaches behind the near plane.
    pub fn screen_bounds(&self) -> (i64, i64, i64, i64) {
        let s = &self.scene.settings;
        // In composite mode without cut faces or slice planes, a ray that misses every busy
        // cells' box ends as it began (nothing to composite): only those boxes are projected.
        let busy_only = s.mode == RenderMode::Composite
            && s.cut_face_opacity.is_none()
            && s.slices_in_view.is_empty();
        let (w, h) = (self.view.full_width as f64, self.view.full_height as f64);
        let all = (i64::MIN, i64::MIN, i64::MAX, i64::MAX);
        let (mut x0, mut y0, mut x1, mut y1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        let mut any = false;
        for p in &self.preps {
            let (lo, hi) = if busy_only {
                match p.busy_box {
                    Some(b) => b,
                    None => continue,
                }
            } else {
                p.vol.bounds()
            };
            any = true;
            for i in 0..8 {
                let c = [
                    if i & 1 != 0 { hi[0] } else { lo[0] },
                    if i & 2 != 0 { hi[1] } else { lo[1] },
                    if i & 4 != 0 { hi[2] } else { lo[2] },
                ];
                let Some((fx, fy, _)) =
                    self.view.camera.project(&self.basis, &self.view.frustum, c)
                else {
                    return all;
                };
                x0 = x0.min(fx * w);
                x1 = x1.max(fx * w);
                y0 = y0.min(fy * h);
                y1 = y1.max(fy * h);
            }
        }
        if !any {
            // Nothing can be seen: an empty rectangle.
            return (0, 0, -1, -1);
        }
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return all;
        }
        let clamp = |v: f64| v.clamp(-1e9, 1e9) as i64;
        (
            clamp(x0.floor()) - 1,
            clamp(y0.floor()) - 1,
            clamp(x1.ceil()) + 1,
            clamp(y1.ceil()) + 1,
        )
    }

    /// The world ray of full-image pixel centre (`x`, `y`) (may be fractional).
    #[inline]
    pub fn ray(&self, x: f64, y: f64) -> (Vec3, Vec3) {
        let fx = x / self.view.full_width as f64;
        let fy = y / self.view.full_height as f64;
        self.view
            .camera
            .ray(&self.basis, &self.view.frustum, fx, fy)
    }

    /// The ray of full-image pixel (`xi`, `yi`) as a frame casts it: through the pixel's centre,
    /// its origin moved back along the ray by `lead`, the pixel's jitter ([`jitter_fraction`] of
    /// the context's step; 0 with jitter off). Samples sit at whole steps from that origin, so
    /// they lie `lead` earlier than whole steps from the eye, and the ray's near plane `lead`
    /// further along it (what [`Self::cast`] and the packet lanes take `lead` for). Every path
    /// (single rays, packets, tiles, eyes) makes a pixel's ray here, from its full-image
    /// position, so the pattern is the same in each.
    pub fn pixel_ray(&self, xi: i64, yi: i64) -> (Vec3, Vec3, f64) {
        let r = self.pixel_rays(&[xi], &[yi]);
        (r.o.map(|v| v[0]), r.d.map(|v| v[0]), r.lead[0])
    }

    /// [`Self::pixel_ray`] of `N` pixels at once, lane `l` the pixel (`xi[l]`, `yi[l]`): the one
    /// definition of a pixel's ray (`pixel_ray` is this with one lane), each lane performing the
    /// same operations in the same order ([`Camera::rays`](voltile_core::camera::Camera::rays)).
    #[inline]
    pub(crate) fn pixel_rays<const N: usize>(&self, xi: &[i64; N], yi: &[i64; N]) -> LaneRays<N> {
        let (w, h) = (self.view.full_width as f64, self.view.full_height as f64);
        let fx: [f64; N] = std::array::from_fn(|l| (xi[l] as f64 + 0.5) / w);
        let fy: [f64; N] = std::array::from_fn(|l| (yi[l] as f64 + 0.5) / h);
        let (mut o, d) = self
            .view
            .camera
            .rays(&self.basis, &self.view.frustum, &fx, &fy);
        let mut lead = [0.0; N];
        if self.jitter {
            let dt = self.preps[0].dt as f64;
            for l in 0..N {
                lead[l] = jitter_fraction(xi[l], yi[l]) * dt;
            }
            for a in 0..3 {
                for l in 0..N {
                    o[a][l] -= d[a][l] * lead[l];
                }
            }
        }
        LaneRays { o, d, lead }
    }

    pub(super) fn shade_ray(&self, d: Vec3) -> ShadeRay {
        let sh = &self.scene.settings.shading;
        let v = [-d[0], -d[1], -d[2]];
        let l = match sh.light {
            Light::Headlight => v,
            Light::Direction(dir) => voltile_core::camera::normalize(dir).unwrap_or(v),
        };
        let h = voltile_core::camera::normalize(voltile_core::camera::add(l, v)).unwrap_or(l);
        ShadeRay {
            ka: sh.ambient,
            kd: sh.diffuse,
            ks: sh.specular,
            l: l.map(|x| x as f32),
            h: h.map(|x| x as f32),
        }
    }

    /// Which volume holds world point `p` (the lens wins inside its box).
    fn volume_at(&self, p: Vec3) -> usize {
        if let Some(l) = self.preps.get(1) {
            let (lo, hi) = l.vol.bounds();
            if (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]) {
                return 1;
            }
        }
        0
    }

    /// Straight TF colour of the data at world point `p`.
    fn straight_at(&self, p: Vec3) -> Option<[f32; 4]> {
        let pr = &self.preps[self.volume_at(p)];
        let v = pr.vol.sample_world(p);
        if v.is_nan() {
            return None;
        }
        Some(pr.lut.straight[pr.lut.index(v)])
    }

    /// The premultiplied colour a composite ray starts with: the cut face's data where the ray
    /// enters through a clip plane or the crop box and cut faces are shown, else nothing.
    pub(super) fn composite_start(&self, o: Vec3, d: Vec3, first: f64, cut: bool) -> [f32; 4] {
        let at = |t: f64| voltile_core::camera::add(o, voltile_core::camera::scale(d, t));
        if let (true, Some(op)) = (cut, self.scene.settings.cut_face_opacity)
            && let Some(c) = self.straight_at(at(first))
        {
            let a = op.clamp(0.0, 1.0);
            return [c[0] * a, c[1] * a, c[2] * a, a];
        }
        [0.0; 4]
    }

    /// An isosurface ray that starts inside the surface (value ≥ `iso` where it enters volume
    /// `vol` at `first`: camera inside, or a clip plane / crop box / the volume's box cutting the
    /// surface) shows the cut face as a cap, shaded with the face's normal: its colour, else
    /// `None`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn iso_cap(
        &self,
        o: Vec3,
        d: Vec3,
        vol: usize,
        first: f64,
        tmin: f64,
        iso: f32,
        shade: ShadeRay,
    ) -> Option<[f32; 4]> {
        let p = &self.preps[vol];
        let ray = VoxRay::new(p.vol, o, d);
        let v0 = with_grid!(p, g => g.sample(ray.at(first as f32)));
        if !(v0 >= iso) {
            return None;
        }
        let (lo, hi) = p.vol.bounds();
        let nrm = self.entry_normal(o, d, lo, hi, tmin);
        Some(self.iso_lit(p, nrm.map(|x| x as f32), iso, shade))
    }

    /// The isovalue's colour in `p`'s table, lit along `normal` when shading is on; opaque.
    fn iso_lit(&self, p: &Prep<'_>, normal: [f32; 3], iso: f32, shade: ShadeRay) -> [f32; 4] {
        let c = p.lut.straight[p.lut.index(iso)];
        let mut rgb = [c[0], c[1], c[2]];
        if self.scene.settings.shading.enabled
            && let Some((diff, spec)) = shade.light(normal, &p.spec)
        {
            rgb = rgb.map(|x| x * diff + spec);
        }
        [rgb[0], rgb[1], rgb[2], 1.0]
    }

    /// The colour of the isosurface hit at `t` along the ray in volume `vol`: the isovalue's
    /// colour, lit with the normal of the gradient there when shading is on; opaque.
    pub(super) fn iso_color(
        &self,
        vol: usize,
        o: Vec3,
        d: Vec3,
        t: f32,
        iso: f32,
        shade: ShadeRay,
    ) -> [f32; 4] {
        let p = &self.preps[vol];
        let ray = VoxRay::new(p.vol, o, d);
        let gr = with_grid!(p, g => g.gradient(g_clamp(&g, ray.at(t))));
        let is = p.inv_spacing;
        self.iso_lit(p, [gr[0] * is[0], gr[1] * is[1], gr[2] * is[2]], iso, shade)
    }

    /// The crossing of a packet lane's isosurface march in volume `vol`, refined by the scalar
    /// bisection between its samples `(t0, v0)` and the one at `t1`: `(t, samples taken)`.
    pub(super) fn iso_hit(
        &self,
        vol: usize,
        o: Vec3,
        d: Vec3,
        iso: f32,
        before: (f32, f32),
        t1: f32,
    ) -> (f32, u64) {
        let p = &self.preps[vol];
        let ray = VoxRay::new(p.vol, o, d);
        let mut n = 0;
        let t = with_grid!(p, g => iso_refine(&g, &ray, p.dt, iso, before, t1, &mut n));
        (t, n)
    }

    /// An isosurface ray that met no surface: the slice plane shown in the view where it has
    /// one, else nothing.
    pub(super) fn iso_end(&self, o: Vec3, d: Vec3, slice_t: Option<f64>) -> [f32; 4] {
        let at = |t: f64| voltile_core::camera::add(o, voltile_core::camera::scale(d, t));
        if let Some(ts) = slice_t
            && let Some(c) = self.straight_at(at(ts))
        {
            return [c[0], c[1], c[2], 1.0];
        }
        [0.0; 4]
    }

    /// A composite ray's end: a slice plane shown in the view, under what was accumulated.
    pub(super) fn composite_end(
        &self,
        o: Vec3,
        d: Vec3,
        acc: [f32; 4],
        alive: bool,
        slice_t: Option<f64>,
    ) -> [f32; 4] {
        let at = |t: f64| voltile_core::camera::add(o, voltile_core::camera::scale(d, t));
        if let (true, Some(ts)) = (alive, slice_t)
            && let Some(c) = self.straight_at(at(ts))
        {
            let w = 1.0 - acc[3];
            return [acc[0] + w * c[0], acc[1] + w * c[1], acc[2] + w * c[2], 1.0];
        }
        acc
    }

    /// Casts one world ray whose origin lies `lead` before its start (see
    /// [`Self::pixel_ray`]; 0 for a ray from the eye). `probe`: an accumulated-opacity threshold
    /// (composite) at which to stop and report the hit.
    pub fn cast(&self, o: Vec3, d: Vec3, lead: f64, probe: Option<f32>) -> RayResult {
        let s = &self.scene.settings;
        let Some(RaySegs {
            segs,
            first,
            cut,
            slice_t,
            tmin,
        }) = self.ray_segments(o, d, lead)
        else {
            return RayResult {
                rgba: [0.0; 4],
                samples: 0,
                hit: None,
            };
        };
        let at = |t: f64| voltile_core::camera::add(o, voltile_core::camera::scale(d, t));
        let shade = self.shade_ray(d);
        let mut samples = 0u64;
        match s.mode {
            RenderMode::Composite => {
                let mut acc = self.composite_start(o, d, first, cut);
                let probe_t = probe.unwrap_or(f32::INFINITY);
                if probe.is_some_and(|p| acc[3] >= p) {
                    return RayResult {
                        rgba: acc,
                        samples,
                        hit: Some((self.volume_at(at(first)), first)),
                    };
                }
                let mut alive = acc[3] < s.early_termination;
                let shading = s.shading.enabled;
                let two_d = s.tf.is_2d();
                for seg in segs.iter() {
                    if !alive {
                        break;
                    }
                    let p = &self.preps[seg.vol];
                    let Some((t0, t1)) = busy_range(p, o, d, seg) else {
                        continue;
                    };
                    let ray = VoxRay::new(p.vol, o, d);
                    let stop = s.early_termination;
                    let (a, n, hit) = with_grid!(p, g => match (two_d, shading) {
                        (false, false) => run_composite::<_, false, false>(&g, p, &ray, t0, t1, &mut acc, shade, stop, probe_t),
                        (false, true) => run_composite::<_, false, true>(&g, p, &ray, t0, t1, &mut acc, shade, stop, probe_t),
                        (true, false) => run_composite::<_, true, false>(&g, p, &ray, t0, t1, &mut acc, shade, stop, probe_t),
                        (true, true) => run_composite::<_, true, true>(&g, p, &ray, t0, t1, &mut acc, shade, stop, probe_t),
                    });
                    samples += n;
                    alive = a;
                    if let Some(t) = hit {
                        return RayResult {
                            rgba: acc,
                            samples,
                            hit: Some((seg.vol, t as f64)),
                        };
                    }
                }
                acc = self.composite_end(o, d, acc, alive, slice_t);
                RayResult {
                    rgba: acc,
                    samples,
                    hit: None,
                }
            }
            RenderMode::Mip => {
                let mut max = f32::NEG_INFINITY;
                let mut best: Option<(usize, f64)> = None;
                for seg in segs.iter() {
                    let p = &self.preps[seg.vol];
                    let ray = VoxRay::new(p.vol, o, d);
                    let (m, tm, n) = with_grid!(p, g => {
                        let mut m = Mip { g: &g, p, max, t_max: f32::NAN, samples: 0 };
                        traverse(p, g.cmax, &ray, seg.t0 as f32, seg.t1 as f32, &mut m);
                        (m.max, m.t_max, m.samples)
                    });
                    samples += n;
                    if m > max {
                        max = m;
                        best = Some((seg.vol, tm as f64));
                    }
                }
                let rgba = match best {
                    Some((v, _)) => {
                        let lut = &self.preps[v].lut;
                        let c = lut.straight[lut.index(max)];
                        [c[0] * c[3], c[1] * c[3], c[2] * c[3], c[3]]
                    }
                    None => [0.0; 4],
                };
                RayResult {
                    rgba,
                    samples,
                    hit: best,
                }
            }
            RenderMode::Isosurface { value } => {
                let iso = value as f32;
                if let Some(rgba) = self.iso_cap(o, d, segs[0].vol, first, tmin, iso, shade) {
                    return RayResult {
                        rgba,
                        samples: 1,
                        hit: Some((segs[0].vol, first)),
                    };
                }
                // The last sample of one segment pairs with the first of the next, so a
                // crossing at a context / lens boundary is not lost.
                let mut carry: Option<(f32, f32)> = None;
                for seg in segs.iter() {
                    let p = &self.preps[seg.vol];
                    let ray = VoxRay::new(p.vol, o, d);
                    let (hit, n) = with_grid!(p, g => {
                        let mut m = Iso { g: &g, p, ray, iso, prev: carry, hit: None, samples: 0 };
                        traverse(p, g.cmax, &ray, seg.t0 as f32, seg.t1 as f32, &mut m);
                        carry = m.prev;
                        (m.hit, m.samples + 4)
                    });
                    samples += n;
                    if let Some(t) = hit {
                        return RayResult {
                            rgba: self.iso_color(seg.vol, o, d, t, iso, shade),
                            samples,
                            hit: Some((seg.vol, t as f64)),
                        };
                    }
                }
                RayResult {
                    rgba: self.iso_end(o, d, slice_t),
                    samples,
                    hit: None,
                }
            }
        }
    }
}

fn g_clamp<T: SampleValue>(g: &Grid<'_, T>, c: [f32; 3]) -> [f32; 3] {
    clamp3(c, g.cmax)
}

/// The jitter of full-image pixel (`xi`, `yi`), in [0, 1): a hash of the position
/// (splitmix64's finaliser), white noise without the lattice that ordered patterns (interleaved
/// gradient noise, R2) print on a smooth surface.
#[inline]
pub(crate) fn jitter_fraction(xi: i64, yi: i64) -> f64 {
    let mut h = (xi as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (yi as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 30;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 27;
    h = h.wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^= h >> 31;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Converts premultiplied RGBA over a straight background to straight RGBA8.
#[inline]
pub(crate) fn finish_pixel(c: [f32; 4], bg: [f32; 4]) -> [u8; 4] {
    let w = 1.0 - c[3].min(1.0);
    let a = c[3] + w * bg[3];
    let rgb = [
        c[0] + w * bg[0] * bg[3],
        c[1] + w * bg[1] * bg[3],
        c[2] + w * bg[2] * bg[3],
    ];
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    if a <= 0.0 {
        return [0, 0, 0, 0];
    }
    let inv = 1.0 / a;
    [q(rgb[0] * inv), q(rgb[1] * inv), q(rgb[2] * inv), q(a)]
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::raycast::fixtures::{blobs, frame_with};
    use crate::scene::RenderSettings;
    use crate::volume::RenderVolume;
    use voltile_core::camera::Camera;
    use voltile_core::tf::{ControlPoint, TransferFunction};

    /// A camera so far away that the sample indices along its rays would pass 2²³ (both paths
    /// used to step at one `k` for ever past 2²⁴) is refused; one just inside the limit
    /// (orthographic, so the volume fills the image) renders, packets equal to single rays.
    #[test]
    fn far_cameras_are_refused_or_finish() {
        let vol = RenderVolume::from_volume(blobs(24)).unwrap();
        let tf = TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 0.0,
                    rgba: [1.0, 1.0, 1.0, 0.0],
                },
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 0.8, 0.6, 0.3],
                },
            ],
        );
        let view = |dist: f64| {
            View::new(
                Camera::orbit([12.0; 3], dist, 30.0, 20.0).orthographic(30.0),
                12,
                10,
            )
        };
        for mode in [RenderMode::Composite, RenderMode::Mip] {
            let mut settings = RenderSettings::new(tf.clone());
            settings.mode = mode;
            let scene = Scene {
                context: &vol,
                lens: None,
                settings: settings.clone(),
            };
            // dt = 1 here: the limit is 2²³ world units to the far corner.
            for dist in [8.5e6, 3e7, 1e12] {
                assert!(FramePrep::new(&scene, &view(dist)).is_err(), "{dist}");
            }
            let (tx, rx) = std::sync::mpsc::channel();
            let vol = vol.clone();
            let v = view(8.3e6);
            std::thread::spawn(move || {
                let scene = Scene {
                    context: &vol,
                    lens: None,
                    settings,
                };
                let slow = frame_with(&scene, &v, None);
                let fast = frame_with(&scene, &v, packet::detect());
                let _ = tx.send((slow.pixels, fast.pixels));
            });
            // A liveness guard, not a timing: the frames take well under a second.
            let (slow, fast) = rx
                .recv_timeout(std::time::Duration::from_secs(300))
                .expect("the far-camera frames finish");
            assert!(
                slow.chunks(4).any(|p| p[0] > 20),
                "{mode:?}: something visible"
            );
            assert_eq!(slow, fast, "{mode:?}");
        }
    }
}
