//! Macro-cell traversal: a ray in a volume's voxel coordinates ([`VoxRay`]), what a marching
//! loop does per sample ([`Marcher`]) and the walk that feeds it ([`traverse`]): jumps across
//! empty cubes by the distance field, an incremental 3D DDA through cells near data, and runs
//! of samples at `t = k·dt` through stretches of cells that must be sampled.

use super::classify::Prep;
use crate::volume::{MACRO_CELL, RenderVolume, fclamp};
use voltile_core::camera::Vec3;

/// A ray in one volume's continuous voxel coordinates, per unit of world distance.
#[derive(Clone, Copy)]
pub(crate) struct VoxRay {
    pub o: [f32; 3],
    pub d: [f32; 3],
    pub inv_d: [f32; 3],
}

impl VoxRay {
    #[inline]
    pub(super) fn new(vol: &RenderVolume, o: Vec3, d: Vec3) -> VoxRay {
        let c = vol.world_to_voxel(o);
        let s = vol.placement().spacing.to_array();
        let dv: [f64; 3] = std::array::from_fn(|a| d[a] / s[a]);
        VoxRay {
            o: c.map(|v| v as f32),
            d: dv.map(|v| v as f32),
            inv_d: dv.map(|v| {
                if v != 0.0 {
                    (1.0 / v) as f32
                } else {
                    f32::INFINITY
                }
            }),
        }
    }
    #[inline(always)]
    pub(super) fn at(&self, t: f32) -> [f32; 3] {
        [
            self.o[0] + self.d[0] * t,
            self.o[1] + self.d[1] * t,
            self.o[2] + self.d[2] * t,
        ]
    }
}

/// What a marching loop does at each sample.
pub(super) trait Marcher {
    /// 0 when the cell must be sampled; otherwise the Chebyshev radius (in cells) of an empty
    /// cube around it that the ray may jump across.
    fn skip(&self, cell: usize) -> u8;
    /// For a cell that must be sampled: the Chebyshev radius (in cells) of a cube around it
    /// that must be sampled throughout (0 or 1: none).
    #[inline(always)]
    fn inside(&self, _cell: usize) -> u8 {
        0
    }
    /// Processes the sample at `t` (coordinates already clamped). False stops the ray.
    fn visit(&mut self, t: f32, c: [f32; 3]) -> bool;
    /// Visits the samples `t = k·dt` from `k` while `t < tend`; returns the next `k` and false
    /// when the ray stopped.
    #[inline(always)]
    fn run(&mut self, ray: &VoxRay, cmax: [f32; 3], dt: f32, k: f32, tend: f32) -> (f32, bool) {
        run_visits(self, ray, cmax, dt, k, tend)
    }
}

/// The sample run of [`Marcher::run`] through [`Marcher::visit`].
#[inline(always)]
pub(super) fn run_visits<M: Marcher + ?Sized>(
    m: &mut M,
    ray: &VoxRay,
    cmax: [f32; 3],
    dt: f32,
    mut k: f32,
    tend: f32,
) -> (f32, bool) {
    let mut t = k * dt;
    while t < tend {
        if !m.visit(t, clamp3(ray.at(t), cmax)) {
            return (k, false);
        }
        k += 1.0;
        t = k * dt;
    }
    (k, true)
}

/// Empty cells at least this far (Chebyshev, in cells) from data are jumped over by
/// relocating past the whole empty cube; nearer ones are crossed by the DDA.
const JUMP_RADIUS: u8 = 3;
/// Sampled cells at least this far from any skippable cell are crossed as a whole cube.
const INSIDE_RADIUS: u8 = 2;

/// `x.ceil()` without a libm call (baseline x86-64 has no rounding instruction); |x| < 2³¹.
#[inline(always)]
pub(crate) fn fast_ceil(x: f32) -> f32 {
    let i = x as i32 as f32;
    if i < x { i + 1.0 } else { i }
}

/// Walks the samples `t = k·dt` in `[t0, t1)`. Empty macro cells are jumped over a whole empty
/// cube at a time (by the distance field); through non-empty cells the walk is an incremental
/// 3D DDA, so crossing a cell costs a few compares. Consecutive cells of one kind (to be sampled,
/// or empty near data) are merged into one stretch with a select for the axis choice, so one
/// sample run covers a whole stretch of data and the loop's branches change direction only
/// where the kind changes.
#[inline(always)]
pub(super) fn traverse<M: Marcher>(
    p: &Prep,
    cmax: [f32; 3],
    ray: &VoxRay,
    t0: f32,
    t1: f32,
    m: &mut M,
) -> bool {
    let dt = p.dt;
    let inv_dt = 1.0 / dt;
    let g = [
        p.cells_n[0] as i32,
        p.cells_n[1] as i32,
        p.cells_n[2] as i32,
    ];
    let stride = [1usize, p.cells_n[0], p.cells_n[0] * p.cells_n[1]];
    let inv_cell = 1.0 / MACRO_CELL as f32;
    let cs = MACRO_CELL as f32;
    // Per axis: +1 / −1 / 0 step, the boundary offset (in cells) of the exit face, tDelta.
    let mut step = [0i32; 3];
    let mut tdelta = [f32::INFINITY; 3];
    for a in 0..3 {
        if ray.d[a] > 0.0 {
            step[a] = 1;
            tdelta[a] = cs * ray.inv_d[a];
        } else if ray.d[a] < 0.0 {
            step[a] = -1;
            tdelta[a] = -cs * ray.inv_d[a];
        }
    }
    // Signed cell-index step per axis.
    let dstride: [isize; 3] = std::array::from_fn(|a| step[a] as isize * stride[a] as isize);
    let axes = Axes {
        step,
        cells: g,
        dstride,
        tdelta,
        t1,
    };
    let mut k = fast_ceil(t0 * inv_dt);
    let mut last_locate = f32::NEG_INFINITY;
    'locate: loop {
        // Progress guarantee: rounding can put a sample on the far side of a cell face, so the
        // DDA may hand back the same sample it was located from; never locate twice at one k.
        if k <= last_locate {
            k = last_locate + 1.0;
        }
        last_locate = k;
        let mut t = k * dt;
        if !(t < t1) {
            return true;
        }
        let c = clamp3(ray.at(t), cmax);
        let mut ci = [
            ((c[0] * inv_cell) as i32).min(g[0] - 1),
            ((c[1] * inv_cell) as i32).min(g[1] - 1),
            ((c[2] * inv_cell) as i32).min(g[2] - 1),
        ];
        let mut cell = ci[0] as usize + stride[1] * ci[1] as usize + stride[2] * ci[2] as usize;
        let mut r = m.skip(cell);
        if r == 0 {
            let big = m.inside(cell);
            if big >= INSIDE_RADIUS {
                // Sample straight through the cube of cells [ci − R + 1, ci + R − 1], all of
                // which must be sampled, without stepping cell by cell.
                let exit = cube_exit(ray, ci, step, big);
                let (next_k, alive) = m.run(ray, cmax, dt, k, exit.min(t1));
                if !alive {
                    return false;
                }
                if next_k > k {
                    k = next_k;
                    continue 'locate;
                }
                // No sample before the cube's exit (rounding): step through by the DDA.
            }
        }
        if r >= JUMP_RADIUS {
            // Leave the empty cube of cells [ci − r + 1, ci + r].
            let exit = cube_exit(ray, ci, step, r);
            k = (k + 1.0).max(fast_ceil(exit * inv_dt));
            continue 'locate;
        }
        // DDA from this cell.
        let mut tmax = [f32::INFINITY; 3];
        for a in 0..3 {
            if step[a] != 0 {
                let face = (ci[a] + (step[a] > 0) as i32) as f32 * cs;
                tmax[a] = (face - ray.o[a]) * ray.inv_d[a];
            }
        }
        loop {
            if r == 0 {
                // Extend the run over the following cells that must be sampled too, so one
                // run covers a whole stretch of data instead of one cell (the per-cell loop
                // exits were the main source of mispredicted branches). The axis choice is
                // a select, not a branch.
                let end = stretch(m, &axes, &mut ci, &mut cell, &mut tmax, &mut r, |nr| {
                    nr == 0
                });
                let (next_k, alive) = m.run(ray, cmax, dt, k, end.min(t1));
                if !alive {
                    return false;
                }
                k = next_k;
                t = k * dt;
            } else {
                // An empty cell near data: cross it, and the empty cells near data after it,
                // without sampling (up to the next cell to sample or to jump from).
                let end = stretch(m, &axes, &mut ci, &mut cell, &mut tmax, &mut r, |nr| {
                    nr != 0 && nr < JUMP_RADIUS
                });
                let tend = end.min(t1);
                if t < tend {
                    k = k.max(fast_ceil(tend * inv_dt));
                    t = k * dt;
                }
            }
            if !(t < t1) {
                return true;
            }
            // Step into the next cell along the axis whose face comes first.
            let a = if tmax[0] <= tmax[1] && tmax[0] <= tmax[2] {
                0
            } else if tmax[1] <= tmax[2] {
                1
            } else {
                2
            };
            let next = ci[a] + step[a];
            if next < 0 || next >= g[a] {
                // Past the last cell: the half-voxel border clamps into it; stay.
                tmax[a] = f32::INFINITY;
                continue;
            }
            ci[a] = next;
            tmax[a] += tdelta[a];
            cell = if step[a] > 0 {
                cell + stride[a]
            } else {
                cell - stride[a]
            };
            r = m.skip(cell);
            if r >= JUMP_RADIUS {
                // Jump across the empty cube around the cell just entered.
                let exit = cube_exit(ray, ci, step, r);
                k = k.max(fast_ceil(exit * inv_dt));
                continue 'locate;
            }
        }
    }
}

/// What a ray's DDA steps by, per axis: direction (+1 / −1 / 0), the grid's cells, the signed
/// cell-index step and the `t` between faces; and the `t` where its segment ends.
struct Axes {
    step: [i32; 3],
    cells: [i32; 3],
    dstride: [isize; 3],
    tdelta: [f32; 3],
    t1: f32,
}

/// Extends a DDA stretch from cell `ci` (index `cell`, next faces at `tmax`) over the following
/// cells whose skip distance `keep` accepts, up to the grid's edge or the segment's end; the DDA
/// state and `r` (the last cell's distance) move along. Returns where the stretch ends (the last
/// cell's exit). The axis choice is a select, not a branch.
#[inline(always)]
fn stretch<M: Marcher>(
    m: &M,
    axes: &Axes,
    ci: &mut [i32; 3],
    cell: &mut usize,
    tmax: &mut [f32; 3],
    r: &mut u8,
    keep: impl Fn(u8) -> bool,
) -> f32 {
    let mut end = tmax[0].min(tmax[1]).min(tmax[2]);
    while end < axes.t1 {
        let m01 = tmax[1] < tmax[0];
        let t01 = if m01 { tmax[1] } else { tmax[0] };
        let a = if tmax[2] < t01 { 2 } else { m01 as usize };
        let next = ci[a] + axes.step[a];
        if next < 0 || next >= axes.cells[a] {
            break;
        }
        let ncell = cell.wrapping_add_signed(axes.dstride[a]);
        let nr = m.skip(ncell);
        if !keep(nr) {
            break;
        }
        ci[a] = next;
        tmax[a] += axes.tdelta[a];
        *cell = ncell;
        *r = nr;
        end = tmax[0].min(tmax[1]).min(tmax[2]);
    }
    end
}

/// The `t` at which a ray leaves the cube of macro cells `[ci − r + 1, ci + r − 1]` around cell
/// `ci` (`step`: the ray's direction per axis, +1 / −1 / 0).
#[inline(always)]
fn cube_exit(ray: &VoxRay, ci: [i32; 3], step: [i32; 3], r: u8) -> f32 {
    let (rf, cs) = (r as f32, MACRO_CELL as f32);
    let mut exit = f32::INFINITY;
    for a in 0..3 {
        if step[a] > 0 {
            exit = exit.min(((ci[a] as f32 + rf) * cs - ray.o[a]) * ray.inv_d[a]);
        } else if step[a] < 0 {
            exit = exit.min(((ci[a] as f32 + 1.0 - rf) * cs - ray.o[a]) * ray.inv_d[a]);
        }
    }
    exit
}

#[inline(always)]
pub(super) fn clamp3(c: [f32; 3], cmax: [f32; 3]) -> [f32; 3] {
    [
        fclamp(c[0], cmax[0]),
        fclamp(c[1], cmax[1]),
        fclamp(c[2], cmax[2]),
    ]
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use crate::raycast::fixtures::blobs;
    use crate::raycast::{FramePrep, render_window};
    use crate::scene::{RenderSettings, Scene, Shading, View};
    use crate::volume::{Classification, RenderVolume};
    use voltile_core::camera::Camera;
    use voltile_core::tf::{ControlPoint, TransferFunction};

    /// The frame prep of `scene` with skipping disabled: every cell must be sampled.
    fn sample_everywhere<'a>(scene: &'a Scene<'a>, view: &View) -> FramePrep<'a> {
        let mut prep = FramePrep::new(scene, view).unwrap();
        for p in prep.preps.iter_mut() {
            let n = p.cells_n;
            let len = n[0] * n[1] * n[2];
            p.class = std::sync::Arc::new(Classification {
                key: 0,
                dist: vec![0; len],
                inside: vec![0; len],
                busy: Some(([0; 3], n.map(|c| c - 1))),
            });
            p.busy_box = Some(p.vol.bounds());
        }
        prep
    }

    /// Empty-space skipping (distance-field jumps, DDA stretches, the busy cells' box and the
    /// screen culling by it) leaves out only samples of zero opacity: every pixel equals the
    /// render that samples every position of every ray.
    #[test]
    fn skipping_changes_no_pixel() {
        let n = 40u64;
        let vol = RenderVolume::from_volume(blobs(n)).unwrap();
        let tf = TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 60.0,
                    rgba: [0.2, 0.3, 0.9, 0.0],
                },
                ControlPoint {
                    value: 90.0,
                    rgba: [0.3, 0.6, 1.0, 0.05],
                },
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 1.0, 0.9, 0.6],
                },
            ],
        );
        let c = n as f64 / 2.0;
        for (shading, spv) in [(false, 1.0), (true, 1.0), (false, 2.5)] {
            let mut s = RenderSettings::new(tf.clone());
            if shading {
                s.shading = Shading::on();
            }
            s.quality.samples_per_voxel = spv;
            let scene = Scene {
                context: &vol,
                lens: None,
                settings: s,
            };
            for az in [10.0, 77.0, 200.0] {
                let view = View::new(Camera::orbit([c; 3], 2.0 * n as f64, az, 25.0), 56, 44);
                let fast = render_window(&FramePrep::new(&scene, &view).unwrap());
                let slow = render_window(&sample_everywhere(&scene, &view));
                assert_eq!(
                    fast.pixels, slow.pixels,
                    "shading {shading} spv {spv} az {az}"
                );
                assert!(fast.pixels.chunks(4).any(|p| p[0] > 40));
                assert!(fast.stats.samples < slow.stats.samples);
            }
        }
    }
}
