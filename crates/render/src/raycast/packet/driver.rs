//! The packet driver: how a window's pixels become packets of eight rays. Bands of rows in
//! parallel, blocks of 4 × 2 pixels; each pixel's ray set up by the scalar code up to its
//! marching ([`FramePrep::composite_lane`] and friends: segments, cut faces, busy-box clip), the
//! packet marched in rounds (one volume per round: context, lens, context) by the kernels, and
//! each lane finished as the scalar cast finishes (slice planes, MIP colour, background). Rays
//! the packets do not handle go through [`FramePrep::cast`].

use super::{Ctx, Isa, LANES, Packet, PacketVoxel, kernels};
use crate::raycast::BAND;
use crate::raycast::classify::Prep;
use crate::raycast::frame::{FramePrep, PixelOut};
use crate::raycast::intervals::{busy_range, ray_box_inv};
use crate::raycast::traverse::{VoxRay, fast_ceil};
use crate::scene::RenderMode;
use crate::volume::{Grid, VolumeData};
use rayon::prelude::*;
use voltile_core::camera::Vec3;

/// The parts of a composite ray to march, in order: volume and `[t0, t1)` (at most three: context,
/// lens, context).
#[derive(Clone, Copy, Default)]
struct Runs {
    r: [(usize, f32, f32); 3],
    n: usize,
}

impl Runs {
    /// Appends the part `[t0, t1)` in volume `vol`; false (nothing appended) when the packets do
    /// not handle that volume (`ok`) or the list is full.
    fn push(&mut self, ok: [bool; 2], vol: usize, t0: f32, t1: f32) -> bool {
        if !ok.get(vol).copied().unwrap_or(false) || self.n == self.r.len() {
            return false;
        }
        self.r[self.n] = (vol, t0, t1);
        self.n += 1;
        true
    }
}

/// How a composite ray starts on the packet path.
enum LaneStart {
    /// Finished without marching: premultiplied RGBA.
    Done([f32; 4]),
    /// Needs the scalar cast (a part in a volume the packets do not handle).
    Scalar,
    /// Parts to march from `acc`, then the slice plane at `slice_t`.
    March {
        acc: [f32; 4],
        runs: Runs,
        slice_t: Option<f64>,
    },
}

impl LaneStart {
    /// Parts to march from nothing accumulated, with no slice plane after them.
    fn from_start(runs: Runs) -> LaneStart {
        LaneStart::March {
            acc: [0.0; 4],
            runs,
            slice_t: None,
        }
    }
}

impl FramePrep<'_> {
    /// [`Self::composite_lane`] for scenes without a lens, clip planes, a crop box or slice
    /// planes (a brick's too): the same operations on the same values, without building the
    /// segment list (the per-ray setup is a third of a packet frame).
    fn composite_lane_simple(&self, o: Vec3, d: Vec3, lead: f64) -> LaneStart {
        let tmin = self.near_t(d) + lead;
        let p = &self.preps[0];
        let inv = d.map(|v| 1.0 / v);
        // A brick: the whole volume's box, then the brick's window (as `ray_segments`).
        let (lo, hi) = match &self.brick {
            Some(b) => b.volume_box,
            None => p.vol.bounds(),
        };
        let Some((b0, mut b1)) = ray_box_inv(o, d, inv, lo, hi) else {
            return LaneStart::Done([0.0; 4]);
        };
        let mut entry = b0.max(tmin);
        if !(entry < b1) || !(0.0 < self.scene.settings.early_termination) {
            return LaneStart::Done([0.0; 4]);
        }
        if let Some(b) = &self.brick {
            let Some((w0, w1)) = b.window(o, d, p.dt as f64) else {
                return LaneStart::Done([0.0; 4]);
            };
            (entry, b1) = (entry.max(w0), b1.min(w1));
            if !(entry < b1) {
                return LaneStart::Done([0.0; 4]);
            }
        }
        let Some((c0, c1)) = p
            .busy_box
            .and_then(|(lo, hi)| ray_box_inv(o, d, inv, lo, hi))
        else {
            return LaneStart::Done([0.0; 4]);
        };
        let (t0, t1) = (entry.max(c0) as f32, b1.min(c1) as f32);
        if !(t0 < t1) {
            return LaneStart::Done([0.0; 4]);
        }
        let mut runs = Runs::default();
        runs.push([true; 2], 0, t0, t1);
        LaneStart::from_start(runs)
    }

    /// [`Self::cast`] of an isosurface ray up to its marching: the cap where the ray starts
    /// inside the surface, else the segments.
    fn iso_lane(&self, o: Vec3, d: Vec3, lead: f64, ok: [bool; 2], iso: f32) -> LaneStart {
        let Some(rs) = self.ray_segments(o, d, lead) else {
            return LaneStart::Done([0.0; 4]);
        };
        let vol = rs.segs[0].vol;
        if let Some(c) = self.iso_cap(o, d, vol, rs.first, rs.tmin, iso, self.shade_ray(d)) {
            return LaneStart::Done(c);
        }
        let mut runs = Runs::default();
        for seg in rs.segs.iter() {
            if !runs.push(ok, seg.vol, seg.t0 as f32, seg.t1 as f32) {
                return LaneStart::Scalar;
            }
        }
        LaneStart::March {
            acc: [0.0; 4],
            runs,
            slice_t: rs.slice_t,
        }
    }

    /// [`Self::cast`] of a MIP ray up to its marching: the segments, unclipped.
    fn mip_lane(&self, o: Vec3, d: Vec3, lead: f64, ok: [bool; 2]) -> LaneStart {
        let Some(rs) = self.ray_segments(o, d, lead) else {
            return LaneStart::Done([0.0; 4]);
        };
        let mut runs = Runs::default();
        for seg in rs.segs.iter() {
            if !runs.push(ok, seg.vol, seg.t0 as f32, seg.t1 as f32) {
                return LaneStart::Scalar;
            }
        }
        LaneStart::from_start(runs)
    }

    /// [`Self::cast`] of a composite ray without a probe, up to its marching: what the scalar
    /// cast does before its segment loop, split so that packets can march the segments. `ok`:
    /// the volumes the packets handle.
    fn composite_lane(&self, o: Vec3, d: Vec3, lead: f64, ok: [bool; 2]) -> LaneStart {
        let Some(rs) = self.ray_segments(o, d, lead) else {
            return LaneStart::Done([0.0; 4]);
        };
        let acc = self.composite_start(o, d, rs.first, rs.cut);
        if !(acc[3] < self.scene.settings.early_termination) {
            return LaneStart::Done(acc);
        }
        let mut runs = Runs::default();
        for seg in rs.segs.iter() {
            if let Some((t0, t1)) = busy_range(&self.preps[seg.vol], o, d, seg)
                && !runs.push(ok, seg.vol, t0, t1)
            {
                return LaneStart::Scalar;
            }
        }
        if runs.n == 0 {
            return LaneStart::Done(self.composite_end(o, d, acc, true, rs.slice_t));
        }
        LaneStart::March {
            acc,
            runs,
            slice_t: rs.slice_t,
        }
    }
}

/// A pixel of a packet: its place among the block's pixels (`offs`, `out`), its world ray,
/// its parts and slice plane.
#[derive(Clone, Copy, Default)]
struct LaneMeta {
    px: usize,
    o: Vec3,
    d: Vec3,
    runs: Runs,
    slice_t: Option<f64>,
}

/// Geometry shared by the pixel blocks of one window.
struct Block {
    w: usize,
    x0: i64,
    y0: i64,
    bounds: (i64, i64, i64, i64),
    bg: [f32; 4],
    shading: bool,
    two_d: bool,
    /// Maximum intensity projection (else composite or isosurface).
    mip: bool,
    /// An isosurface at this value (else composite or MIP).
    iso: Option<f32>,
    /// The packet build.
    isa: Isa,
    /// No lens, clip planes, crop box or slice planes.
    simple: bool,
}

/// Renders the pixels `xs × rows` of a band (full-image row of the band's first row: `y0`) as
/// one packet of up to eight composite rays; returns the samples taken. `ctxs`: the packet
/// context of each volume (context, lens) the packets handle; `pk`: the band's packet, reused
/// from block to block (what a lane reads is set for it here or in the rounds).
#[allow(clippy::too_many_arguments)]
fn packet_block<T: PacketVoxel, P: PixelOut>(
    prep: &FramePrep<'_>,
    ctxs: &[Option<Ctx<'_, T>>; 2],
    geo: &Block,
    pk: &mut Packet,
    chunk: &mut [P],
    y0: i64,
    rows: std::ops::Range<usize>,
    xs: std::ops::Range<usize>,
) -> u64 {
    let ok = [ctxs[0].is_some(), ctxs[1].is_some()];
    let (cx0, cy0, cx1, cy1) = geo.bounds;
    pk.live = [false; LANES];
    pk.max = [f32::NEG_INFINITY; LANES];
    pk.prev_set = [false; LANES];
    pk.crossed = [false; LANES];
    pk.samples = 0;
    // MIP: the volume whose segment gave each lane's maximum; isosurface: the volume whose
    // segment the lane met the surface in.
    let mut best: [Option<usize>; LANES] = [None; LANES];
    let mut meta = [LaneMeta::default(); LANES];
    let mut nl = 0;
    let mut n = 0u64;
    // The block's pixels inside the bounds (the others are the background at once): their
    // offsets `offs`, colours `out` and positions, one lane each, rays set up together.
    let (mut offs, mut out) = ([0usize; LANES], [[0.0f32; 4]; LANES]);
    let (mut xi, mut yi) = ([0i64; LANES], [0i64; LANES]);
    let mut m = 0;
    for r in rows {
        let y = y0 + r as i64;
        for x in xs.clone() {
            let (off, xx) = ((r * geo.w + x) * 4, geo.x0 + x as i64);
            if xx < cx0 || xx > cx1 || y < cy0 || y > cy1 {
                P::put(&mut chunk[off..off + 4], [0.0; 4], geo.bg);
                continue;
            }
            (offs[m], xi[m], yi[m]) = (off, xx, y);
            m += 1;
        }
    }
    if m == 0 {
        return 0;
    }
    let rays = prep.pixel_rays(&xi, &yi);
    let ray = |l: usize| {
        let at = |v: &[[f64; LANES]; 3]| [v[0][l], v[1][l], v[2][l]];
        (at(&rays.o), at(&rays.d), rays.lead[l])
    };
    for (l, slot) in out.iter_mut().enumerate().take(m) {
        let (o, d, lead) = ray(l);
        let start = if geo.mip {
            prep.mip_lane(o, d, lead, ok)
        } else if let Some(iso) = geo.iso {
            prep.iso_lane(o, d, lead, ok, iso)
        } else if geo.simple {
            prep.composite_lane_simple(o, d, lead)
        } else {
            prep.composite_lane(o, d, lead, ok)
        };
        match start {
            LaneStart::Done(c) => *slot = c,
            LaneStart::Scalar => {
                let res = prep.cast(o, d, lead, None);
                n += res.samples;
                *slot = res.rgba;
            }
            LaneStart::March { acc, runs, slice_t } => {
                pk.live[nl] = true;
                for (c, v) in acc.iter().enumerate() {
                    pk.acc[c][nl] = *v;
                }
                if geo.shading {
                    let sr = prep.shade_ray(d);
                    for a in 0..3 {
                        pk.l[a][nl] = sr.l[a];
                        pk.h[a][nl] = sr.h[a];
                    }
                }
                meta[nl] = LaneMeta {
                    px: l,
                    o,
                    d,
                    runs,
                    slice_t,
                };
                nl += 1;
            }
        }
    }
    // Rounds: each marches, for one volume, the next part of every live lane whose next part
    // lies in that volume (one round without a lens; up to three with one), so each lane
    // composites its parts in its own front-to-back order.
    let mut next = [0usize; LANES];
    loop {
        let pending: [bool; LANES] =
            std::array::from_fn(|l| l < nl && pk.live[l] && next[l] < meta[l].runs.n);
        let Some(vol) = (0..nl)
            .find(|&l| pending[l])
            .map(|l| meta[l].runs.r[next[l]].0)
        else {
            break;
        };
        let (Some(ctx), p) = (&ctxs[vol], &prep.preps[vol]) else {
            break;
        };
        let inv_dt = 1.0 / p.dt;
        let mut aside = [false; LANES];
        for l in 0..nl {
            if pending[l] && meta[l].runs.r[next[l]].0 == vol {
                let (_, t0, t1) = meta[l].runs.r[next[l]];
                let ray = VoxRay::new(p.vol, meta[l].o, meta[l].d);
                for a in 0..3 {
                    pk.o[a][l] = ray.o[a];
                    pk.d[a][l] = ray.d[a];
                    pk.inv_d[a][l] = ray.inv_d[a];
                }
                pk.k0[l] = fast_ceil(t0 * inv_dt);
                pk.t1[l] = t1;
                next[l] += 1;
            } else if pk.live[l] {
                // Not in this round: kept out of the march, live again after it.
                aside[l] = true;
                pk.live[l] = false;
            }
        }
        if geo.mip {
            let before = pk.max;
            kernels::march_mip(ctx, &p.vol.cells().minmax, pk, geo.isa);
            for l in 0..nl {
                if pk.live[l] && pk.max[l] > before[l] {
                    best[l] = Some(vol);
                }
            }
        } else if let Some(iso) = geo.iso {
            let before = pk.crossed;
            kernels::march_iso(ctx, iso, pk, geo.isa);
            for l in 0..nl {
                if pk.crossed[l] && !before[l] {
                    best[l] = Some(vol);
                }
            }
        } else {
            kernels::march(ctx, pk, geo.shading, geo.two_d, geo.isa);
        }
        for (l, a) in aside.iter().enumerate() {
            pk.live[l] |= *a;
        }
    }
    n += pk.samples;
    for (lane, m) in meta[..nl].iter().enumerate() {
        if let Some(iso) = geo.iso {
            let c = match best[lane] {
                Some(vol) => {
                    let before = (pk.cross_t0[lane], pk.cross_v0[lane]);
                    let (t, k) = prep.iso_hit(vol, m.o, m.d, iso, before, pk.cross_t[lane]);
                    // The gradient at the hit counts four, as in the scalar cast.
                    n += k + 4;
                    prep.iso_color(vol, m.o, m.d, t, iso, prep.shade_ray(m.d))
                }
                None => prep.iso_end(m.o, m.d, m.slice_t),
            };
            out[m.px] = c;
            continue;
        }
        if geo.mip {
            let c = match best[lane] {
                Some(v) => {
                    let lut = &prep.preps[v].lut;
                    let c = lut.straight[lut.index(pk.max[lane])];
                    [c[0] * c[3], c[1] * c[3], c[2] * c[3], c[3]]
                }
                None => [0.0; 4],
            };
            out[m.px] = c;
            continue;
        }
        let acc = [
            pk.acc[0][lane],
            pk.acc[1][lane],
            pk.acc[2][lane],
            pk.acc[3][lane],
        ];
        out[m.px] = prep.composite_end(m.o, m.d, acc, pk.live[lane], m.slice_t);
    }
    put_block(chunk, &offs[..m], &out[..m], geo.bg);
    n
}

/// Writes the colours `c` of a block's pixels at the offsets `offs` (equal lengths).
fn put_block<P: PixelOut>(chunk: &mut [P], offs: &[usize], c: &[[f32; 4]], bg: [f32; 4]) {
    for (&o, c) in offs.iter().zip(c) {
        P::put(&mut chunk[o..o + 4], *c, bg);
    }
}

/// The packet context of one volume, when the packets handle it (voxel type `T`, sizes).
fn packet_ctx<'a, T: PacketVoxel>(
    prep: &'a FramePrep<'_>,
    p: &'a Prep<'_>,
    grid: &'a Grid<'a, T>,
) -> Option<Ctx<'a, T>> {
    if !Ctx::supported(grid, &p.class.dist) {
        return None;
    }
    let sh = &prep.scene.settings.shading;
    Some(Ctx {
        grid,
        dist: &p.class.dist,
        cells_n: p.cells_n,
        dt: p.dt,
        lut: &p.lut,
        spec: &p.spec,
        inv_spacing: p.inv_spacing,
        ka: sh.ambient,
        kd: sh.diffuse,
        ks: sh.specular,
        lim: prep.scene.settings.early_termination,
        table_loads: voltile_core::cpu::table_loads(),
    })
}

/// The window's pixels by packets, band by band in parallel; `None` when the context volume is
/// one the packet code does not handle. Returns the samples taken.
fn packet_frame<T: PacketVoxel, P: PixelOut>(
    prep: &FramePrep<'_>,
    grid: &Grid<'_, T>,
    geo: &Block,
    pixels: &mut [P],
) -> Option<u64> {
    let c0 = packet_ctx(prep, &prep.preps[0], grid)?;
    // The lens in packets too when it has the context's voxel type.
    let lens = prep.preps.get(1);
    let lens_grid = lens.and_then(|l| T::slice(l.vol.data()).map(|d| l.vol.grid(d)));
    let c1 = match (lens, &lens_grid) {
        (Some(l), Some(g)) => packet_ctx(prep, l, g),
        _ => None,
    };
    let ctxs = [Some(c0), c1];
    let w = geo.w;
    Some(
        pixels
            .par_chunks_mut(BAND * w * 4)
            .enumerate()
            .map(|(band, chunk)| {
                let mut n = 0u64;
                let mut pk = Packet::default();
                let rows = chunk.len() / (w * 4);
                let y0 = geo.y0 + (band * BAND) as i64;
                for r in (0..rows).step_by(2) {
                    for x in (0..w).step_by(4) {
                        n += packet_block(
                            prep,
                            &ctxs,
                            geo,
                            &mut pk,
                            chunk,
                            y0,
                            r..(r + 2).min(rows),
                            x..(x + 4).min(w),
                        );
                    }
                }
                n
            })
            .sum(),
    )
}

/// The window's pixels by packets (`bounds`: [`FramePrep::screen_bounds`]), marched by the
/// kernel build `isa`; `None`, with the pixels untouched, when the context volume is one the
/// packets do not handle. Returns the samples taken.
pub(crate) fn render_packets<P: PixelOut>(
    prep: &FramePrep<'_>,
    isa: Isa,
    bounds: (i64, i64, i64, i64),
    pixels: &mut [P],
) -> Option<u64> {
    let win = prep.view.window;
    let s = &prep.scene.settings;
    let geo = Block {
        w: win.width as usize,
        x0: win.x as i64,
        y0: win.y as i64,
        bounds,
        bg: s.background,
        shading: s.shading.enabled,
        two_d: s.tf.is_2d(),
        mip: s.mode == RenderMode::Mip,
        iso: match s.mode {
            RenderMode::Isosurface { value } => Some(value as f32),
            _ => None,
        },
        isa,
        simple: prep.preps.len() == 1
            && s.clip_planes.is_empty()
            && s.crop.is_none()
            && s.slices_in_view.is_empty(),
    };
    let p0 = &prep.preps[0];
    match p0.vol.data() {
        VolumeData::U8(d) => packet_frame(prep, &p0.vol.grid(d), &geo, pixels),
        VolumeData::U16(d) => packet_frame(prep, &p0.vol.grid(d), &geo, pixels),
        VolumeData::I16(d) => packet_frame(prep, &p0.vol.grid(d), &geo, pixels),
        VolumeData::F32(d) => packet_frame(prep, &p0.vol.grid(d), &geo, pixels),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::raycast::fixtures::{blobs, frame_with};
    use crate::raycast::packet::{builds, detect};
    use crate::scene::{RenderSettings, Scene, Shading, View};
    use crate::volume::RenderVolume;
    use voltile_core::camera::Camera;
    use voltile_core::tf::{ControlPoint, TransferFunction};
    use voltile_core::{Dims, Volume};

    /// Packets of rays (AVX2) give bit-identical pixels to the scalar path: perspective and
    /// orthographic cameras, shaded and unshaded, several sample rates, clip planes with cut
    /// faces, a crop box, slice planes in the view, a lens, early termination, a camera inside
    /// the volume, odd window sizes and tiles, non-cubic and thin volumes, a 2D function.
    #[test]
    fn packets_equal_the_scalar_path() {
        use crate::scene::{Axis, ClipPlane};
        use voltile_core::camera::PixelRect;
        use voltile_core::tf::Widget;
        let n = 40u64;
        let vol = RenderVolume::from_volume(blobs(n)).unwrap();
        let odd =
            RenderVolume::from_volume(Volume::<u8>::from_fn(Dims::new(37, 29, 23), |x, y, z| {
                ((x * 7 + y * 3 + z * 5) % 200) as u8
            }))
            .unwrap();
        let thin =
            RenderVolume::from_volume(Volume::<u8>::from_fn(Dims::new(1, 30, 30), |_, y, z| {
                (y * 8 + z) as u8
            }))
            .unwrap();
        // Thin along y or z (steps zeroed: the packets handle those), two voxels along x.
        let flat = |d: Dims| {
            RenderVolume::from_volume(Volume::<u8>::from_fn(d, |x, y, z| {
                (60 + (x * 5 + y * 7 + z * 3) % 190) as u8
            }))
            .unwrap()
        };
        // Two slabs of data far apart, seen straight along x: the packets' jumps across the
        // empty cells between them end exactly at the far slab's cells.
        let slab = RenderVolume::from_volume(Volume::<u8>::from_fn(
            Dims::new(64, 20, 20),
            |x, y, z| match x {
                0 | 1 => 80,
                57 | 58 => (120 + (y * 5 + z * 3) % 130) as u8,
                _ => 0,
            },
        ))
        .unwrap();
        let along_x = View::new(
            Camera::look_at([-30.0, 10.2, 9.9], [20.0, 10.2, 9.9], [0.0, 0.0, 1.0])
                .orthographic(24.0),
            36,
            30,
        );
        let thin_y = flat(Dims::new(30, 1, 30));
        let thin_z = flat(Dims::new(30, 30, 1));
        let two_x = flat(Dims::new(2, 30, 30));
        let src =
            crate::volume::MemorySource::pyramid_u8(blobs(n), 2, voltile_core::Spacing::default());
        let coarse = crate::volume::load_context(&src, 1).unwrap();
        let lens =
            crate::volume::load_lens(&src, 0, &voltile_core::Region::new([8, 8, 8], [28, 30, 26]))
                .unwrap();
        let tf = TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 50.0,
                    rgba: [0.2, 0.3, 0.9, 0.0],
                },
                ControlPoint {
                    value: 90.0,
                    rgba: [0.3, 0.6, 1.0, 0.08],
                },
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 1.0, 0.9, 0.7],
                },
            ],
        );
        let c = n as f64 / 2.0;
        let persp = |az: f64| View::new(Camera::orbit([c; 3], 2.0 * n as f64, az, 25.0), 57, 43);
        let ortho = View::new(
            Camera::orbit([c; 3], 2.0 * n as f64, 140.0, -30.0).orthographic(1.3 * n as f64),
            50,
            38,
        );
        let inside = View::new(
            Camera::look_at([c - 3.0, c - 12.0, c + 2.0], [c; 3], [0.0, 0.0, 1.0]),
            48,
            36,
        );
        let mut cases: Vec<(
            String,
            RenderSettings,
            &RenderVolume,
            Option<&RenderVolume>,
            View,
        )> = Vec::new();
        for shading in [false, true] {
            for spv in [1.0, 2.5, 0.6] {
                let mut s = RenderSettings::new(tf.clone());
                if shading {
                    s.shading = Shading::on();
                }
                s.quality.samples_per_voxel = spv;
                for az in [10.0, 77.0, 200.0] {
                    cases.push((
                        format!("shading {shading} spv {spv} az {az}"),
                        s.clone(),
                        &vol,
                        None,
                        persp(az),
                    ));
                }
                cases.push((
                    format!("ortho shading {shading} spv {spv}"),
                    s.clone(),
                    &vol,
                    None,
                    ortho,
                ));
            }
            let mut s = RenderSettings::new(tf.clone());
            s.shading.enabled = shading;
            s.clip_planes = vec![
                ClipPlane {
                    point: [c; 3],
                    normal: [0.3, -1.0, 0.2],
                },
                ClipPlane {
                    point: [c + 8.0, c, c],
                    normal: [-1.0, 0.1, 0.0],
                },
            ];
            s.cut_face_opacity = Some(0.6);
            s.crop = Some(([3.0, 2.0, 5.0], [36.0, 38.0, 33.0]));
            cases.push((
                format!("clipped shading {shading}"),
                s.clone(),
                &vol,
                None,
                persp(35.0),
            ));
            cases.push((
                format!("clipped ortho shading {shading}"),
                s,
                &vol,
                None,
                ortho,
            ));
            let mut s = RenderSettings::new(tf.clone());
            s.shading.enabled = shading;
            s.slices_in_view = vec![(Axis::Z, c + 3.0), (Axis::X, c - 6.0)];
            s.early_termination = 0.6;
            cases.push((
                format!("slices, early stop, shading {shading}"),
                s.clone(),
                &vol,
                None,
                persp(120.0),
            ));
            cases.push((
                format!("camera inside, shading {shading}"),
                s.clone(),
                &vol,
                None,
                inside,
            ));
            cases.push((
                format!("lens shading {shading}"),
                s.clone(),
                &coarse,
                Some(&lens),
                persp(60.0),
            ));
            let mut sl = RenderSettings::new(tf.clone());
            sl.shading.enabled = shading;
            for (i, az) in [15.0, 160.0, 290.0].into_iter().enumerate() {
                cases.push((
                    format!("lens az {az} shading {shading}"),
                    sl.clone(),
                    &coarse,
                    Some(&lens),
                    persp(az),
                ));
                sl.quality.samples_per_voxel = [2.3, 0.8, 1.0][i];
            }
            sl.clip_planes = vec![ClipPlane {
                point: [c; 3],
                normal: [0.2, 0.9, -0.3],
            }];
            sl.cut_face_opacity = Some(0.4);
            cases.push((
                format!("lens clipped ortho shading {shading}"),
                sl,
                &coarse,
                Some(&lens),
                ortho,
            ));
            cases.push((
                format!("non-cubic shading {shading}"),
                s.clone(),
                &odd,
                None,
                persp(300.0),
            ));
            cases.push((
                format!("thin shading {shading}"),
                s.clone(),
                &thin,
                None,
                persp(90.0),
            ));
            cases.push((
                format!("slab along x shading {shading}"),
                s.clone(),
                &slab,
                None,
                along_x,
            ));
            for (label, v) in [("y", &thin_y), ("z", &thin_z), ("2 x", &two_x)] {
                cases.push((
                    format!("thin {label} shading {shading}"),
                    s.clone(),
                    v,
                    None,
                    persp(70.0),
                ));
            }
        }
        // Other voxel types: the same field as u16 (scaled), i16 (scaled, shifted negative)
        // and f32 with NaN voxels, each with the transfer function mapped onto its values.
        let b = blobs(n);
        let wide = RenderVolume::from_volume(Volume::<u16>::from_fn(b.dims(), |x, y, z| {
            b.get(x, y, z) as u16 * 201 + (x as u16 % 3)
        }))
        .unwrap();
        let signed = RenderVolume::from_volume(Volume::<i16>::from_fn(b.dims(), |x, y, z| {
            b.get(x, y, z) as i16 * 90 - 9000 - (y as i16 % 2)
        }))
        .unwrap();
        let float = RenderVolume::from_volume(Volume::<f32>::from_fn(b.dims(), |x, y, z| {
            if (x * 7 + y * 13 + z * 3) % 61 == 0 {
                f32::NAN
            } else {
                b.get(x, y, z) as f32 / 255.0 + 0.001 * z as f32
            }
        }))
        .unwrap();
        let mapped = |lo: f64, hi: f64| {
            let mut t = tf.clone();
            t.domain = [lo, hi];
            for p in t.points.iter_mut() {
                p.value = lo + (hi - lo) * p.value / 255.0;
            }
            t
        };
        for (label, v, t) in [
            ("u16", &wide, mapped(0.0, 255.0 * 201.0 + 2.0)),
            ("i16", &signed, mapped(-9001.0, 255.0 * 90.0 - 9000.0)),
            ("f32", &float, mapped(0.0, 1.04)),
        ] {
            for shading in [false, true] {
                let mut s = RenderSettings::new(t.clone());
                s.shading.enabled = shading;
                cases.push((
                    format!("{label} shading {shading}"),
                    s.clone(),
                    v,
                    None,
                    persp(250.0),
                ));
                s.quality.samples_per_voxel = 1.7;
                cases.push((
                    format!("{label} ortho shading {shading}"),
                    s,
                    v,
                    None,
                    ortho,
                ));
            }
        }
        let mut two_d = tf.clone();
        two_d.widgets.push(Widget {
            value_range: [100.0, 255.0],
            gradient_range: [0.0, 40.0],
            color: [1.0, 0.4, 0.2],
            opacity: 0.5,
            profile: Default::default(),
        });
        two_d.widgets.push(Widget {
            value_range: [40.0, 120.0],
            gradient_range: [10.0, 200.0],
            color: [0.2, 0.9, 0.4],
            opacity: 0.3,
            profile: voltile_core::tf::OpacityProfile::Tent,
        });
        for shading in [false, true] {
            let mut s = RenderSettings::new(two_d.clone());
            s.shading.enabled = shading;
            cases.push((
                format!("2D shading {shading}"),
                s.clone(),
                &vol,
                None,
                persp(45.0),
            ));
            cases.push((
                format!("2D ortho shading {shading}"),
                s.clone(),
                &vol,
                None,
                ortho,
            ));
            s.quality.samples_per_voxel = 1.6;
            cases.push((
                format!("2D lens shading {shading}"),
                s,
                &coarse,
                Some(&lens),
                persp(200.0),
            ));
        }
        // Maximum intensity projection.
        for (label, v, t, lens_vol) in [
            ("u8", &vol, tf.clone(), None),
            ("lens", &coarse, tf.clone(), Some(&lens)),
            ("u16", &wide, mapped(0.0, 255.0 * 201.0 + 2.0), None),
            ("i16", &signed, mapped(-9001.0, 255.0 * 90.0 - 9000.0), None),
            ("f32", &float, mapped(0.0, 1.04), None),
        ] {
            let mut s = RenderSettings::new(t);
            s.mode = RenderMode::Mip;
            cases.push((format!("MIP {label}"), s.clone(), v, lens_vol, persp(130.0)));
            s.clip_planes = vec![ClipPlane {
                point: [c; 3],
                normal: [-0.4, 0.5, 0.8],
            }];
            s.quality.samples_per_voxel = 1.4;
            cases.push((format!("MIP {label} clipped ortho"), s, v, lens_vol, ortho));
        }
        // Isosurfaces: each voxel type (the f32 one with NaN voxels), a lens (the crossing
        // carried from one volume's part to the next), clip planes and a crop box (caps where a
        // ray starts inside the surface), slice planes behind missed surfaces, a camera inside,
        // several sample rates, shaded and not.
        for (label, v, t, iso, lens_vol) in [
            ("u8", &vol, tf.clone(), 120.0, None),
            ("lens", &coarse, tf.clone(), 100.0, Some(&lens)),
            (
                "u16",
                &wide,
                mapped(0.0, 255.0 * 201.0 + 2.0),
                110.0 * 201.0,
                None,
            ),
            (
                "i16",
                &signed,
                mapped(-9001.0, 255.0 * 90.0 - 9000.0),
                130.0 * 90.0 - 9000.0,
                None,
            ),
            ("f32", &float, mapped(0.0, 1.04), 0.45, None),
        ] {
            for shading in [false, true] {
                let mut s = RenderSettings::new(t.clone());
                s.mode = RenderMode::Isosurface { value: iso };
                s.shading.enabled = shading;
                for (az, spv) in [(20.0, 1.0), (150.0, 0.7), (260.0, 2.2)] {
                    s.quality.samples_per_voxel = spv;
                    cases.push((
                        format!("iso {label} shading {shading} az {az}"),
                        s.clone(),
                        v,
                        lens_vol,
                        persp(az),
                    ));
                }
                cases.push((
                    format!("iso {label} ortho shading {shading}"),
                    s.clone(),
                    v,
                    lens_vol,
                    ortho,
                ));
                cases.push((
                    format!("iso {label} inside shading {shading}"),
                    s.clone(),
                    v,
                    lens_vol,
                    inside,
                ));
                s.clip_planes = vec![ClipPlane {
                    point: [c; 3],
                    normal: [0.3, -1.0, 0.2],
                }];
                s.crop = Some(([3.0, 2.0, 5.0], [36.0, 38.0, 33.0]));
                s.slices_in_view = vec![(Axis::Z, c - 9.0)];
                cases.push((
                    format!("iso {label} clipped, slice, shading {shading}"),
                    s,
                    v,
                    lens_vol,
                    persp(80.0),
                ));
            }
        }
        let mut differ = 0;
        for (name, settings, context, lens, view) in cases {
            let scene = Scene {
                context,
                lens,
                settings,
            };
            let slow = frame_with(&scene, &view, None);
            // Every packet build this CPU runs.
            let mut fast = slow.clone();
            for isa in builds() {
                fast = frame_with(&scene, &view, Some(isa));
                let bad = fast
                    .pixels
                    .chunks(4)
                    .zip(slow.pixels.chunks(4))
                    .filter(|(a, b)| a != b)
                    .count();
                assert_eq!(
                    bad, 0,
                    "{name} ({isa:?}): pixels differ between packets and single rays"
                );
            }
            assert!(
                fast.pixels.chunks(4).any(|p| p[0] > 20),
                "{name}: something visible"
            );
            differ += (fast.stats.samples != slow.stats.samples) as usize;
            // An odd tile of the packet render is the same part of the full frame.
            let tile = view.tile(PixelRect::new(7, 5, 23, 19));
            let t = frame_with(&scene, &tile, detect());
            for y in 0..19u32 {
                for x in 0..23u32 {
                    assert_eq!(
                        t.pixel(x, y),
                        fast.pixel(x + 7, y + 5),
                        "{name}: tile pixel {x},{y}"
                    );
                }
            }
        }
        if detect().is_some() {
            // The packets did run (they take the union of their lanes' samples).
            assert!(differ > 10, "{differ}");
        }
    }
}
