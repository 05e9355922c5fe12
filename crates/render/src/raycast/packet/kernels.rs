//! The packet kernels: marching a [`Packet`]'s live lanes through their segments, compositing
//! ([`march`]) or maximum intensity projection ([`march_mip`]). The kernels are written once
//! (`kernels!`) and compiled twice, for AVX2 and with AVX-512F/VL enabled as well ([`Isa`]);
//! both marches share one step routine (`Walk::lanes`: which lanes sample at a sample index;
//! `Walk::locate`: their positions, macro cells and the cells' distances; `Walk::skip`: the
//! packet's next sample index when no lane must sample; `Walk::cells`: the trilinear cells of
//! the sample positions).
//!
//! This is the render crate's one `unsafe` exception: the gathers take raw pointers (their
//! indices are clamped into the slice first, so every read is in bounds whatever the inputs),
//! two stores write whole local arrays, and the `#[target_feature]` entries are called only with
//! the [`Isa`] token of the run-time CPU detection (`voltile_core::cpu`).

use super::{Ctx, Isa, Kind, LANES, Packet, PacketVoxel};
use crate::raycast::classify::SPEC_N;
use crate::volume::{CellPos, Grid};
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// A packet jumps over empty cells only when every lane is at least this many macro cells from
/// a cell that must be sampled (256³ bench, one thread: 1 → 106, 2 → 97, 3 → 92, 4 → 97 ms).
const PACKET_JUMP: i32 = 3;

/// Marches the packet's live lanes through their segments with the build `isa`. Call only when
/// [`Ctx::supported`] said yes, with every live lane's `t1 / dt` below [`MAX_K`](super::MAX_K)
/// (else the loop may not end; `FramePrep::new` refuses cameras that far away).
pub(crate) fn march<T: PacketVoxel>(
    ctx: &Ctx<'_, T>,
    p: &mut Packet,
    shade: bool,
    two_d: bool,
    isa: Isa,
) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: `isa` holds the token of the run-time detection for its build
        // (`voltile_core::cpu::avx2` / `avx512`, the only way to get one), so this CPU executes
        // every instruction that build enables; the functions have no other precondition (their
        // gathers clamp their indices into the slices). Unsafe only because they are
        // `#[target_feature]` functions called from baseline code; measured reason in
        // ARCHITECTURE.md (composite frames ≈ 2× cheaper in CPU time).
        #[allow(unsafe_code)]
        unsafe {
            match (isa, shade, two_d) {
                (Isa::Avx2(_), true, true) => avx2::composite::<T, true, true>(ctx, p),
                (Isa::Avx2(_), true, false) => avx2::composite::<T, true, false>(ctx, p),
                (Isa::Avx2(_), false, true) => avx2::composite::<T, false, true>(ctx, p),
                (Isa::Avx2(_), false, false) => avx2::composite::<T, false, false>(ctx, p),
                (Isa::Avx512(_), true, true) => avx512::composite::<T, true, true>(ctx, p),
                (Isa::Avx512(_), true, false) => avx512::composite::<T, true, false>(ctx, p),
                (Isa::Avx512(_), false, true) => avx512::composite::<T, false, true>(ctx, p),
                (Isa::Avx512(_), false, false) => avx512::composite::<T, false, false>(ctx, p),
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (ctx, p, shade, two_d, isa);
        unreachable!("packets are x86-64 only; no ISA token exists elsewhere")
    }
}

/// Maximum intensity projection over the live lanes' segments: `p.max` per lane becomes the
/// largest of it and the samples (a cell is sampled when some lane's cell holds data above that
/// lane's maximum; an extra sample cannot exceed its lane's maximum, so it changes nothing).
/// Call only as [`march`]; `minmax` is the volume's macro-cell min / max.
pub(crate) fn march_mip<T: PacketVoxel>(
    ctx: &Ctx<'_, T>,
    minmax: &[[f32; 2]],
    p: &mut Packet,
    isa: Isa,
) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: as in `march`: `isa` holds the run-time detection's token for its build, so
        // the CPU executes every instruction that build enables; nothing else is required.
        #[allow(unsafe_code)]
        unsafe {
            match isa {
                Isa::Avx2(_) => avx2::mip(ctx, minmax, p),
                Isa::Avx512(_) => avx512::mip(ctx, minmax, p),
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (ctx, minmax, p, isa);
        unreachable!("packets are x86-64 only; no ISA token exists elsewhere")
    }
}

/// Isosurface march over the live lanes' segments: each lane takes the samples at the indices
/// whose cell must be sampled for it (the cells whose value range holds `iso`), the scalar walk's
/// samples; the first pair of them on either side of `iso` (no NaN between) ends the lane, with
/// the pair in `p.cross_*` (`p.crossed`). `p.prev_*` carries each lane's last sample in and out.
/// Call only as [`march`].
pub(crate) fn march_iso<T: PacketVoxel>(ctx: &Ctx<'_, T>, iso: f32, p: &mut Packet, isa: Isa) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: as in `march`: `isa` holds the run-time detection's token for its build, so
        // the CPU executes every instruction that build enables; nothing else is required.
        #[allow(unsafe_code)]
        unsafe {
            match isa {
                Isa::Avx2(_) => avx2::iso(ctx, iso, p),
                Isa::Avx512(_) => avx512::iso(ctx, iso, p),
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (ctx, iso, p, isa);
        unreachable!("packets are x86-64 only; no ISA token exists elsewhere")
    }
}

/// The kernels, compiled once per build ([`Isa`]): the same source with different target
/// features.
macro_rules! kernels {
    ($features:literal) => {
        use super::*;

        #[target_feature(enable = $features)]
        fn load(a: &[f32; LANES]) -> __m256 {
            _mm256_setr_ps(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7])
        }

        #[target_feature(enable = $features)]
        fn store(v: __m256) -> [f32; LANES] {
            let mut out = [0.0f32; LANES];
            // SAFETY: `out` holds exactly eight f32; an unaligned store writes those 32 bytes.
            #[allow(unsafe_code)]
            unsafe {
                _mm256_storeu_ps(out.as_mut_ptr(), v)
            };
            out
        }

        #[target_feature(enable = $features)]
        fn store_i(v: __m256i) -> [i32; LANES] {
            let mut out = [0i32; LANES];
            // SAFETY: `out` holds exactly eight i32; an unaligned store writes those 32 bytes.
            #[allow(unsafe_code)]
            unsafe {
                _mm256_storeu_si256(out.as_mut_ptr().cast(), v)
            };
            out
        }

        /// `table[idx]` per lane, the indices clamped to the table first.
        #[target_feature(enable = $features)]
        fn gather_f32(table: &[f32], idx: __m256i) -> __m256 {
            if table.is_empty() || table.len() > i32::MAX as usize {
                return _mm256_setzero_ps();
            }
            let i = _mm256_min_epu32(idx, _mm256_set1_epi32((table.len() - 1) as i32));
            // SAFETY: every lane of `i` is at most `len − 1` (unsigned minimum above, `len − 1` < 2³¹
            // so the index is non-negative as i32), so each 4-byte read at `table + 4·i` lies inside
            // `table`.
            #[allow(unsafe_code)]
            unsafe {
                _mm256_i32gather_ps::<4>(table.as_ptr(), i)
            }
        }

        /// `table[idx]` per lane as one vector per channel: each lane's entry read whole (one
        /// 16-byte load) and the eight entries transposed, instead of one gather per channel;
        /// the indices clamped to the table first. The same values as four `gather_f32`.
        #[target_feature(enable = $features)]
        fn table_rgba(table: &[[f32; 4]], idx: __m256i) -> [__m256; 4] {
            let last = table.len().saturating_sub(1);
            let i = store_i(idx);
            let row = |l: usize| {
                let e = table
                    .get((i[l] as u32 as usize).min(last))
                    .copied()
                    .unwrap_or([0.0; 4]);
                _mm_setr_ps(e[0], e[1], e[2], e[3])
            };
            // Lanes l and l + 4 share a register; a 4 × 4 transpose in each 128-bit half.
            let a = _mm256_set_m128(row(4), row(0));
            let b = _mm256_set_m128(row(5), row(1));
            let c = _mm256_set_m128(row(6), row(2));
            let d = _mm256_set_m128(row(7), row(3));
            let t0 = _mm256_unpacklo_ps(a, b);
            let t1 = _mm256_unpackhi_ps(a, b);
            let t2 = _mm256_unpacklo_ps(c, d);
            let t3 = _mm256_unpackhi_ps(c, d);
            [
                _mm256_shuffle_ps::<0x44>(t0, t2),
                _mm256_shuffle_ps::<0xEE>(t0, t2),
                _mm256_shuffle_ps::<0x44>(t1, t3),
                _mm256_shuffle_ps::<0xEE>(t1, t3),
            ]
        }

        /// The four bytes at `data[addr .. addr + 4]` per lane as a little-endian u32, the addresses
        /// clamped to `len − 4` first.
        #[target_feature(enable = $features)]
        fn gather_u32(data: &[u8], addr: __m256i) -> __m256i {
            if data.len() < 4 || data.len() > i32::MAX as usize {
                return _mm256_setzero_si256();
            }
            let a = _mm256_min_epu32(addr, _mm256_set1_epi32((data.len() - 4) as i32));
            // SAFETY: every lane of `a` is at most `len − 4` (unsigned minimum above; non-negative as
            // i32 because `len` < 2³¹), so each 4-byte read at `data + a` lies inside `data`; gathers
            // need no alignment.
            #[allow(unsafe_code)]
            unsafe {
                _mm256_i32gather_epi32::<1>(data.as_ptr().cast(), a)
            }
        }

        /// The four bytes at element `idx` of `data` per lane as a little-endian u32 (two 16-bit
        /// voxels, or one 32-bit), the indices clamped first so that the four bytes lie inside `data`.
        #[target_feature(enable = $features)]
        fn gather_elem<T: PacketVoxel>(data: &[T], idx: __m256i) -> __m256i {
            let size = std::mem::size_of::<T>();
            let need = 4usize.div_ceil(size);
            // The limit is on the element index (as for `gather_u32`), not on the byte offset:
            // the gather scales the sign-extended index in 64-bit address arithmetic.
            if data.len() < need || data.len() > i32::MAX as usize {
                return _mm256_setzero_si256();
            }
            let a = _mm256_min_epu32(idx, _mm256_set1_epi32((data.len() - need) as i32));
            let ptr = data.as_ptr().cast::<i32>();
            // SAFETY: every lane of `a` is at most `len − ⌈4 / size⌉` (unsigned minimum above,
            // non-negative as i32 because `len` ≤ i32::MAX), so each 4-byte read at
            // `data + size·a` (computed in 64 bits, no overflow) lies inside `data`; gathers need
            // no alignment.
            #[allow(unsafe_code)]
            unsafe {
                match size {
                    1 => _mm256_i32gather_epi32::<1>(ptr, a),
                    2 => _mm256_i32gather_epi32::<2>(ptr, a),
                    _ => _mm256_i32gather_epi32::<4>(ptr, a),
                }
            }
        }

        /// `data[idx]` per lane (bytes), for indices below `data.len()`.
        #[target_feature(enable = $features)]
        fn gather_u8(data: &[u8], idx: __m256i) -> __m256i {
            let lim = _mm256_set1_epi32(data.len().saturating_sub(4) as i32);
            let a = _mm256_min_epu32(idx, lim);
            let sh = _mm256_slli_epi32::<3>(_mm256_sub_epi32(idx, a));
            let w = _mm256_srlv_epi32(gather_u32(data, a), sh);
            _mm256_and_si256(w, _mm256_set1_epi32(0xff))
        }

        /// `round_index` of the scalar path, eight-wide: round half to even by the magic constant.
        #[target_feature(enable = $features)]
        fn round_index(x: __m256) -> __m256i {
            let magic = _mm256_set1_ps(crate::volume::ROUND_MAGIC);
            let bits = _mm256_castps_si256(_mm256_add_ps(x, magic));
            _mm256_and_si256(
                _mm256_sub_epi32(
                    bits,
                    _mm256_set1_epi32(crate::volume::ROUND_MAGIC.to_bits() as i32),
                ),
                _mm256_set1_epi32(0x007f_ffff),
            )
        }

        /// `fclamp(v, hi)`: NaN and negatives → 0, then at most `hi`.
        #[target_feature(enable = $features)]
        fn fclamp(v: __m256, hi: __m256) -> __m256 {
            _mm256_min_ps(_mm256_max_ps(v, _mm256_setzero_ps()), hi)
        }

        /// `base_and_fraction` of the scalar path: trilinear base index (≤ `max`) and fraction.
        #[target_feature(enable = $features)]
        fn base_frac(x: __m256, max: __m256i) -> (__m256i, __m256) {
            let i = _mm256_min_epu32(round_index(_mm256_sub_ps(x, _mm256_set1_ps(0.5))), max);
            (i, _mm256_sub_ps(x, _mm256_cvtepi32_ps(i)))
        }

        #[target_feature(enable = $features)]
        fn lerp(a: __m256, b: __m256, f: __m256) -> __m256 {
            _mm256_add_ps(a, _mm256_mul_ps(_mm256_sub_ps(b, a), f))
        }

        /// Trilinear interpolation in the cells with base sample `i` (per lane), as the scalar
        /// `Grid::trilinear`: the voxel pairs (x, x + 1) of the four rows come from four gathers.
        #[target_feature(enable = $features)]
        fn trilinear<T: PacketVoxel>(g: &Grid<'_, T>, i: __m256i, f: [__m256; 3]) -> __m256 {
            let (sy, sz) = (g.step[1] as i32, g.step[2] as i32);
            let row = |off: i32| {
                pair(
                    g.data,
                    _mm256_add_epi32(i, _mm256_set1_epi32(off)),
                    sy + sz - off,
                )
            };
            let (c000, c100) = row(0);
            let (c010, c110) = row(sy);
            let (c001, c101) = row(sz);
            let (c011, c111) = row(sy + sz);
            let [fx, fy, fz] = f;
            let c00 = lerp(c000, c100, fx);
            let c10 = lerp(c010, c110, fx);
            let c01 = lerp(c001, c101, fx);
            let c11 = lerp(c011, c111, fx);
            let c0 = lerp(c00, c10, fy);
            let c1 = lerp(c01, c11, fy);
            lerp(c0, c1, fz)
        }

        /// Voxels `i` and `i + 1` per lane as floats (exact conversions, as `SampleValue::to_f32`).
        /// `i` is at most `len − 2 − rest` for the lanes that matter (the base of the farthest row lies
        /// `rest` further on); u8 reads four bytes, so the last voxels are read from a clamped address
        /// and shifted back.
        #[target_feature(enable = $features)]
        fn pair<T: PacketVoxel>(data: &[T], i: __m256i, rest: i32) -> (__m256, __m256) {
            match T::KIND {
                Kind::U8 => {
                    let lim = data.len().saturating_sub(4 + rest.max(0) as usize) as i32;
                    let base = _mm256_min_epu32(i, _mm256_set1_epi32(lim));
                    let sh = _mm256_slli_epi32::<3>(_mm256_sub_epi32(i, base));
                    let w = _mm256_srlv_epi32(gather_elem(data, base), sh);
                    let lo = _mm256_set1_epi32(0xff);
                    (
                        _mm256_cvtepi32_ps(_mm256_and_si256(w, lo)),
                        _mm256_cvtepi32_ps(_mm256_and_si256(_mm256_srli_epi32::<8>(w), lo)),
                    )
                }
                Kind::U16 => {
                    let w = gather_elem(data, i);
                    (
                        _mm256_cvtepi32_ps(_mm256_and_si256(w, _mm256_set1_epi32(0xffff))),
                        _mm256_cvtepi32_ps(_mm256_srli_epi32::<16>(w)),
                    )
                }
                Kind::I16 => {
                    let w = gather_elem(data, i);
                    (
                        _mm256_cvtepi32_ps(_mm256_srai_epi32::<16>(_mm256_slli_epi32::<16>(w))),
                        _mm256_cvtepi32_ps(_mm256_srai_epi32::<16>(w)),
                    )
                }
                Kind::F32 => (
                    _mm256_castsi256_ps(gather_elem(data, i)),
                    _mm256_castsi256_ps(gather_elem(
                        data,
                        _mm256_add_epi32(i, _mm256_set1_epi32(1)),
                    )),
                ),
            }
        }

        /// Smallest lane.
        #[target_feature(enable = $features)]
        fn hmin(v: __m256) -> f32 {
            let m = _mm_min_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
            let m = _mm_min_ps(m, _mm_movehl_ps(m, m));
            let m = _mm_min_ss(m, _mm_shuffle_ps::<1>(m, m));
            _mm_cvtss_f32(m)
        }

        /// A lane mask from per-lane flags.
        #[target_feature(enable = $features)]
        fn mask_of(flags: &[bool; LANES]) -> __m256 {
            let bits: [f32; LANES] = std::array::from_fn(|i| {
                if flags[i] {
                    f32::from_bits(u32::MAX)
                } else {
                    0.0
                }
            });
            load(&bits)
        }

        /// Per-lane flags from a lane mask.
        #[target_feature(enable = $features)]
        fn flags_of(m: __m256) -> [bool; LANES] {
            let bits = _mm256_movemask_ps(m);
            std::array::from_fn(|i| bits & (1 << i) != 0)
        }

        /// A packet's rays and the volume's walk constants, loaded once per march, with the step
        /// routine both marches share: where the lanes are at a sample index ([`Walk::lanes`],
        /// [`Walk::locate`]) and where the packet goes when no lane must sample there
        /// ([`Walk::skip`]).
        struct Walk {
            o: [__m256; 3],
            d: [__m256; 3],
            inv_d: [__m256; 3],
            /// Lanes whose direction is positive / negative, per axis.
            dpos: [__m256; 3],
            dneg: [__m256; 3],
            /// Each lane's first sample index and segment end.
            k0: __m256,
            t1: __m256,
            dt: f32,
            inv_dt: f32,
            /// Grid: position clamp, largest trilinear base, y and z strides.
            cmax: [__m256; 3],
            bmax: [__m256i; 3],
            stride: [__m256i; 2],
            /// Macro cells: last index per axis, y and z strides, 1 / cell size.
            cell_last: [__m256i; 3],
            cell_stride: [__m256i; 2],
            inv_cell: __m256,
        }

        impl Walk {
            #[target_feature(enable = $features)]
            fn new<T: PacketVoxel>(ctx: &Ctx<'_, T>, p: &Packet) -> Walk {
                let g = ctx.grid;
                let zero = _mm256_setzero_ps();
                let d = p.d.map(|a| load(&a));
                let cn = ctx.cells_n.map(|c| c as i32);
                Walk {
                    o: p.o.map(|a| load(&a)),
                    d,
                    inv_d: p.inv_d.map(|a| load(&a)),
                    dpos: d.map(|v| _mm256_cmp_ps::<_CMP_GT_OQ>(v, zero)),
                    dneg: d.map(|v| _mm256_cmp_ps::<_CMP_LT_OQ>(v, zero)),
                    k0: load(&p.k0),
                    t1: load(&p.t1),
                    dt: ctx.dt,
                    inv_dt: 1.0 / ctx.dt,
                    cmax: g.cmax.map(|v| _mm256_set1_ps(v)),
                    bmax: g.base_max.map(|m| _mm256_set1_epi32(m as i32)),
                    stride: [1, 2].map(|a| _mm256_set1_epi32(g.stride[a] as i32)),
                    cell_last: cn.map(|c| _mm256_set1_epi32(c - 1)),
                    cell_stride: [cn[0], cn[0] * cn[1]].map(|s| _mm256_set1_epi32(s)),
                    inv_cell: _mm256_set1_ps(1.0 / crate::volume::MACRO_CELL as f32),
                }
            }

            /// The first sample index of any lane in `live` (infinite when none).
            #[target_feature(enable = $features)]
            fn first(&self, live: __m256) -> f32 {
                hmin(_mm256_blendv_ps(
                    _mm256_set1_ps(f32::INFINITY),
                    self.k0,
                    live,
                ))
            }

            /// The lanes in `live` that sample at index `k`: `(pending, valid)`, the live lanes
            /// still in their segment and those of them that have started (`k ≥ k0`). `None`
            /// when no lane samples at `k`, which then moves on: to the first start of the lanes
            /// that start later, or to infinity when no live lane has a sample left (or that
            /// start is not past `k`).
            #[target_feature(enable = $features)]
            #[inline]
            fn lanes(&self, k: &mut f32, live: __m256) -> Option<(__m256, __m256)> {
                let tv = _mm256_set1_ps(*k * self.dt);
                let pending = _mm256_and_ps(live, _mm256_cmp_ps::<_CMP_LT_OQ>(tv, self.t1));
                if _mm256_movemask_ps(pending) == 0 {
                    *k = f32::INFINITY;
                    return None;
                }
                let kv = _mm256_set1_ps(*k);
                let valid = _mm256_and_ps(pending, _mm256_cmp_ps::<_CMP_GE_OQ>(kv, self.k0));
                if _mm256_movemask_ps(valid) == 0 {
                    // Only lanes that start later: go to the first of their starts.
                    let inf = _mm256_set1_ps(f32::INFINITY);
                    let next = hmin(_mm256_blendv_ps(inf, self.k0, pending));
                    *k = if next > *k { next } else { f32::INFINITY };
                    return None;
                }
                Some((pending, valid))
            }

            /// The sample positions at index `k` (clamped to the grid), their macro cells (per
            /// axis, and as an index) and the cells' distances from `dist` (0: to be sampled).
            #[target_feature(enable = $features)]
            #[inline]
            fn locate(&self, dist: &[u8], k: f32) -> ([__m256; 3], [__m256i; 3], __m256i, __m256i) {
                let tv = _mm256_set1_ps(k * self.dt);
                let c: [__m256; 3] = std::array::from_fn(|a| {
                    fclamp(
                        _mm256_add_ps(self.o[a], _mm256_mul_ps(self.d[a], tv)),
                        self.cmax[a],
                    )
                });
                let ci: [__m256i; 3] = std::array::from_fn(|a| {
                    _mm256_min_epi32(
                        _mm256_cvttps_epi32(_mm256_mul_ps(c[a], self.inv_cell)),
                        self.cell_last[a],
                    )
                });
                let cell = _mm256_add_epi32(
                    ci[0],
                    _mm256_add_epi32(
                        _mm256_mullo_epi32(ci[1], self.cell_stride[0]),
                        _mm256_mullo_epi32(ci[2], self.cell_stride[1]),
                    ),
                );
                (c, ci, cell, gather_u8(dist, cell))
            }

            /// The next sample index when no lane must sample at `k` (`r`: the lanes' skip
            /// distances, at least 1 for the valid lanes), infinity when it would not advance.
            /// Next to data (some valid lane less than PACKET_JUMP cells from a cell to sample)
            /// that is `k + 1`: a jump would skip one or two samples at the end of a long
            /// dependency chain (position, cell, distance, exit, minimum over the lanes), and
            /// testing the next sample is cheaper because its position does not wait for this
            /// step's loads. Otherwise the first sample any lane may need when each valid lane
            /// leaves the empty cube of cells `[ci − r + 1, ci + r − 1]` around its cell and each
            /// later lane starts at its `k0`.
            #[target_feature(enable = $features)]
            #[inline]
            fn skip(&self, k: f32, lanes: (__m256, __m256), ci: [__m256i; 3], r: __m256i) -> f32 {
                let near = _mm256_and_ps(
                    lanes.1,
                    _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(PACKET_JUMP), r)),
                );
                if _mm256_movemask_ps(near) != 0 {
                    return k + 1.0;
                }
                let next = self.jump_target(lanes, ci, r).max(k + 1.0);
                if next > k { next } else { f32::INFINITY }
            }

            /// The first sample index any lane may need when every valid lane leaves the empty
            /// cube of cells `[ci − r + 1, ci + r − 1]` around its cell (its macro-cell distance
            /// `r` ≥ 1; the scalar walk's exit formula) and the pending lanes that have not
            /// started yet start at `k0`. Out-of-range exits give a small index, i.e. a single
            /// step.
            #[target_feature(enable = $features)]
            #[inline]
            fn jump_target(&self, lanes: (__m256, __m256), ci: [__m256i; 3], r: __m256i) -> f32 {
                let (pending, valid) = lanes;
                let one = _mm256_set1_ps(1.0);
                let inf = _mm256_set1_ps(f32::INFINITY);
                let cs = _mm256_set1_ps(crate::volume::MACRO_CELL as f32);
                let rf = _mm256_cvtepi32_ps(r);
                let mut exit = inf;
                for a in 0..3 {
                    let cf = _mm256_cvtepi32_ps(ci[a]);
                    let fwd = _mm256_mul_ps(_mm256_add_ps(cf, rf), cs);
                    let back = _mm256_mul_ps(_mm256_sub_ps(_mm256_add_ps(cf, one), rf), cs);
                    let e_fwd = _mm256_mul_ps(_mm256_sub_ps(fwd, self.o[a]), self.inv_d[a]);
                    let e_back = _mm256_mul_ps(_mm256_sub_ps(back, self.o[a]), self.inv_d[a]);
                    let e = _mm256_blendv_ps(
                        _mm256_blendv_ps(inf, e_back, self.dneg[a]),
                        e_fwd,
                        self.dpos[a],
                    );
                    exit = _mm256_min_ps(exit, e);
                }
                // fast_ceil(exit / dt).
                let x = _mm256_mul_ps(exit, _mm256_set1_ps(self.inv_dt));
                let xi = _mm256_cvtepi32_ps(_mm256_cvttps_epi32(x));
                let kn = _mm256_blendv_ps(
                    xi,
                    _mm256_add_ps(xi, one),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(xi, x),
                );
                hmin(_mm256_blendv_ps(
                    _mm256_blendv_ps(inf, self.k0, pending),
                    kn,
                    valid,
                ))
            }

            /// The trilinear cells at positions `c`: base sample index, and per axis the base
            /// and the fraction (for [`trilinear`] and the gradient).
            #[target_feature(enable = $features)]
            #[inline]
            fn cells(&self, c: &[__m256; 3]) -> (__m256i, [__m256i; 3], [__m256; 3]) {
                let (xi, fx) = base_frac(c[0], self.bmax[0]);
                let (yi, fy) = base_frac(c[1], self.bmax[1]);
                let (zi, fz) = base_frac(c[2], self.bmax[2]);
                let i = _mm256_add_epi32(
                    xi,
                    _mm256_add_epi32(
                        _mm256_mullo_epi32(yi, self.stride[0]),
                        _mm256_mullo_epi32(zi, self.stride[1]),
                    ),
                );
                (i, [xi, yi, zi], [fx, fy, fz])
            }
        }

        #[target_feature(enable = $features)]
        pub(super) fn mip<T: PacketVoxel>(ctx: &Ctx<'_, T>, minmax: &[[f32; 2]], p: &mut Packet) {
            let g = ctx.grid;
            let cell_max = minmax.as_flattened();
            let walk = Walk::new(ctx, p);
            let live = mask_of(&p.live);
            let mut max = load(&p.max);
            let mut samples = 0u64;
            let mut k = walk.first(live);
            while k.is_finite() {
                let Some(lanes) = walk.lanes(&mut k, live) else {
                    continue;
                };
                let valid = lanes.1;
                let (c, ci, cell, r) = walk.locate(ctx.dist, k);
                // The scalar walk's skip: distance 0 but no value above the lane's maximum → 1.
                let data = _mm256_cmpeq_epi32(r, _mm256_setzero_si256());
                let top = gather_f32(
                    cell_max,
                    _mm256_add_epi32(_mm256_slli_epi32::<1>(cell), _mm256_set1_epi32(1)),
                );
                let above = _mm256_cmp_ps::<_CMP_NLE_UQ>(top, max);
                let busy = _mm256_and_ps(_mm256_and_ps(valid, _mm256_castsi256_ps(data)), above);
                if _mm256_movemask_ps(busy) == 0 {
                    k = walk.skip(
                        k,
                        lanes,
                        ci,
                        _mm256_blendv_epi8(r, _mm256_set1_epi32(1), data),
                    );
                    continue;
                }
                let (i, _, f) = walk.cells(&c);
                let v = trilinear(g, i, f);
                samples += _mm256_movemask_ps(valid).count_ones() as u64;
                let up = _mm256_and_ps(valid, _mm256_cmp_ps::<_CMP_GT_OQ>(v, max));
                max = _mm256_blendv_ps(max, v, up);
                k += 1.0;
            }
            p.max = store(max);
            p.samples += samples;
        }

        #[target_feature(enable = $features)]
        pub(super) fn iso<T: PacketVoxel>(ctx: &Ctx<'_, T>, iso: f32, p: &mut Packet) {
            let g = ctx.grid;
            let walk = Walk::new(ctx, p);
            let mut live = mask_of(&p.live);
            let isov = _mm256_set1_ps(iso);
            let mut has = mask_of(&p.prev_set);
            let (mut pt, mut pv) = (load(&p.prev_t), load(&p.prev_v));
            let mut crossed = mask_of(&p.crossed);
            let (mut ct0, mut cv0, mut ct) =
                (load(&p.cross_t0), load(&p.cross_v0), load(&p.cross_t));
            let mut samples = 0u64;
            let mut k = walk.first(live);
            while k.is_finite() {
                let Some(lanes) = walk.lanes(&mut k, live) else {
                    continue;
                };
                let (c, ci, _, r) = walk.locate(ctx.dist, k);
                // A lane's own samples: where its cell must be sampled (the scalar walk's).
                let own = _mm256_and_ps(
                    lanes.1,
                    _mm256_castsi256_ps(_mm256_cmpeq_epi32(r, _mm256_setzero_si256())),
                );
                if _mm256_movemask_ps(own) == 0 {
                    k = walk.skip(k, lanes, ci, r);
                    continue;
                }
                let (i, _, f) = walk.cells(&c);
                let v = trilinear(g, i, f);
                samples += _mm256_movemask_ps(own).count_ones() as u64;
                let t = _mm256_set1_ps(k * walk.dt);
                let number = _mm256_cmp_ps::<_CMP_ORD_Q>(v, v);
                let side = _mm256_xor_ps(
                    _mm256_cmp_ps::<_CMP_LT_OQ>(v, isov),
                    _mm256_cmp_ps::<_CMP_LT_OQ>(pv, isov),
                );
                let cross = _mm256_and_ps(_mm256_and_ps(own, has), _mm256_and_ps(number, side));
                if _mm256_movemask_ps(cross) != 0 {
                    ct0 = _mm256_blendv_ps(ct0, pt, cross);
                    cv0 = _mm256_blendv_ps(cv0, pv, cross);
                    ct = _mm256_blendv_ps(ct, t, cross);
                    crossed = _mm256_or_ps(crossed, cross);
                    live = _mm256_andnot_ps(cross, live);
                }
                // The other own lanes: a NaN forgets the last sample, a number becomes it.
                let keep = _mm256_andnot_ps(cross, own);
                has = _mm256_blendv_ps(has, number, keep);
                pt = _mm256_blendv_ps(pt, t, keep);
                pv = _mm256_blendv_ps(pv, v, keep);
                k += 1.0;
            }
            p.live = flags_of(live);
            p.prev_set = flags_of(has);
            p.prev_t = store(pt);
            p.prev_v = store(pv);
            p.crossed = flags_of(crossed);
            p.cross_t0 = store(ct0);
            p.cross_v0 = store(cv0);
            p.cross_t = store(ct);
            p.samples += samples;
        }

        #[target_feature(enable = $features)]
        pub(super) fn composite<T: PacketVoxel, const SHADE: bool, const TWO_D: bool>(
            ctx: &Ctx<'_, T>,
            p: &mut Packet,
        ) {
            let g = ctx.grid;
            let lut = ctx.lut;
            let rgba = lut.rgba.as_flattened();
            let zero = _mm256_setzero_ps();
            let one = _mm256_set1_ps(1.0);
            let walk = Walk::new(ctx, p);
            let mut live = mask_of(&p.live);
            let mut acc = p.acc.map(|a| load(&a));
            let (l, h) = (p.l.map(|a| load(&a)), p.h.map(|a| load(&a)));
            let bmax_i = g.base_max.map(|m| m as i32);
            let lim = _mm256_set1_ps(ctx.lim);
            let (d0, scale, top) = (
                _mm256_set1_ps(lut.d0),
                _mm256_set1_ps(lut.scale),
                _mm256_set1_ps(lut.top),
            );
            let nmax = _mm256_set1_epi32(lut.n as i32 - 1);
            let ntop = _mm256_set1_ps((lut.n - 1) as f32);
            let nrow = _mm256_set1_epi32(lut.n as i32);
            let gscale = _mm256_set1_ps(lut.gscale.unwrap_or(0.0));
            let is = ctx.inv_spacing.map(|v| _mm256_set1_ps(v));
            let (ka, kd, ks) = (
                _mm256_set1_ps(ctx.ka),
                _mm256_set1_ps(ctx.kd),
                _mm256_set1_ps(ctx.ks),
            );
            let sign = _mm256_set1_ps(-0.0);
            let mut samples = 0u64;

            // First sample index of any live lane.
            let mut k = walk.first(live);
            while k.is_finite() {
                let Some(lanes) = walk.lanes(&mut k, live) else {
                    continue;
                };
                let valid = lanes.1;
                let (c, ci, _, r) = walk.locate(ctx.dist, k);
                let busy = _mm256_and_ps(
                    valid,
                    _mm256_castsi256_ps(_mm256_cmpeq_epi32(r, _mm256_setzero_si256())),
                );
                if _mm256_movemask_ps(busy) == 0 {
                    // No lane must sample here: step or jump to the first sample any lane may
                    // need (each valid lane's distance r ≥ 1).
                    k = walk.skip(k, lanes, ci, r);
                    continue;
                }

                // Sample every valid lane at k.
                let (i, base, f) = walk.cells(&c);
                let v = trilinear(g, i, f);
                let vi = _mm256_min_epu32(
                    round_index(fclamp(_mm256_mul_ps(_mm256_sub_ps(v, d0), scale), top)),
                    nmax,
                );
                samples += _mm256_movemask_ps(valid).count_ones() as u64;
                // NaN samples (float data) add nothing, as in the scalar loop.
                let mut m = if T::KIND == Kind::F32 {
                    _mm256_and_ps(valid, _mm256_cmp_ps::<_CMP_ORD_Q>(v, v))
                } else {
                    valid
                };
                // 2D: every sample's gradient magnitude picks the table row.
                let mut grad = [zero; 3];
                let mut row = _mm256_setzero_si256();
                if TWO_D {
                    let mbits = _mm256_movemask_ps(m);
                    if mbits != 0 {
                        samples += 4 * mbits.count_ones() as u64;
                        grad = gradient(g, i, base, f, c, bmax_i, mbits);
                        let gm = _mm256_sqrt_ps(_mm256_add_ps(
                            _mm256_add_ps(
                                _mm256_mul_ps(grad[0], grad[0]),
                                _mm256_mul_ps(grad[1], grad[1]),
                            ),
                            _mm256_mul_ps(grad[2], grad[2]),
                        ));
                        // `(gm · gscale + 0.5) as usize` capped at n − 1 (NaN → 0).
                        let x = _mm256_add_ps(_mm256_mul_ps(gm, gscale), _mm256_set1_ps(0.5));
                        let x = _mm256_min_ps(_mm256_max_ps(x, zero), ntop);
                        row = _mm256_mullo_epi32(_mm256_cvttps_epi32(x), nrow);
                    }
                }
                let entry = _mm256_add_epi32(row, vi);
                let s: [__m256; 4] = if ctx.table_loads {
                    table_rgba(&lut.rgba, entry)
                } else {
                    let v4 = _mm256_slli_epi32::<2>(entry);
                    std::array::from_fn(|ch| {
                        gather_f32(rgba, _mm256_add_epi32(v4, _mm256_set1_epi32(ch as i32)))
                    })
                };
                let mut rgb = [s[0], s[1], s[2]];
                if TWO_D {
                    // Transparent samples are skipped (as in the scalar visit).
                    m = _mm256_and_ps(m, _mm256_cmp_ps::<_CMP_GT_OQ>(s[3], zero));
                }
                if SHADE {
                    // Transparent samples are skipped (as in the scalar loop: no gradient, no
                    // composite).
                    m = _mm256_and_ps(m, _mm256_cmp_ps::<_CMP_GT_OQ>(s[3], zero));
                    let mbits = _mm256_movemask_ps(m);
                    if mbits != 0 {
                        let gr = if TWO_D {
                            grad
                        } else {
                            samples += 4 * mbits.count_ones() as u64;
                            gradient(g, i, base, f, c, bmax_i, mbits)
                        };
                        let gw = [
                            _mm256_mul_ps(gr[0], is[0]),
                            _mm256_mul_ps(gr[1], is[1]),
                            _mm256_mul_ps(gr[2], is[2]),
                        ];
                        let len2 = _mm256_add_ps(
                            _mm256_add_ps(_mm256_mul_ps(gw[0], gw[0]), _mm256_mul_ps(gw[1], gw[1])),
                            _mm256_mul_ps(gw[2], gw[2]),
                        );
                        let lit = _mm256_cmp_ps::<_CMP_GT_OQ>(len2, _mm256_set1_ps(1e-12));
                        let inv = _mm256_div_ps(one, _mm256_sqrt_ps(len2));
                        let dot = |u: &[__m256; 3]| {
                            let x = _mm256_add_ps(
                                _mm256_add_ps(
                                    _mm256_mul_ps(gw[0], u[0]),
                                    _mm256_mul_ps(gw[1], u[1]),
                                ),
                                _mm256_mul_ps(gw[2], u[2]),
                            );
                            _mm256_andnot_ps(sign, _mm256_mul_ps(x, inv))
                        };
                        let ndl = dot(&l);
                        let ndh = dot(&h);
                        let si = _mm256_min_epi32(
                            _mm256_max_epi32(
                                _mm256_cvttps_epi32(_mm256_add_ps(
                                    _mm256_mul_ps(ndh, _mm256_set1_ps(SPEC_N as f32)),
                                    _mm256_set1_ps(0.5),
                                )),
                                _mm256_setzero_si256(),
                            ),
                            _mm256_set1_epi32(SPEC_N as i32),
                        );
                        let diff = _mm256_add_ps(ka, _mm256_mul_ps(kd, ndl));
                        let sp =
                            _mm256_mul_ps(_mm256_mul_ps(ks, gather_f32(&ctx.spec[..], si)), s[3]);
                        for ch in &mut rgb {
                            let shaded = _mm256_add_ps(_mm256_mul_ps(*ch, diff), sp);
                            *ch = _mm256_blendv_ps(*ch, shaded, lit);
                        }
                    }
                }
                // Front to back, only the lanes that sample.
                let w = _mm256_sub_ps(one, acc[3]);
                for ch in 0..3 {
                    let nv = _mm256_add_ps(acc[ch], _mm256_mul_ps(w, rgb[ch]));
                    acc[ch] = _mm256_blendv_ps(acc[ch], nv, m);
                }
                let na = _mm256_add_ps(acc[3], _mm256_mul_ps(w, s[3]));
                acc[3] = _mm256_blendv_ps(acc[3], na, m);
                let done = _mm256_and_ps(m, _mm256_cmp_ps::<_CMP_NLT_UQ>(acc[3], lim));
                live = _mm256_andnot_ps(done, live);
                k += 1.0;
            }
            p.live = flags_of(live);
            p.acc = acc.map(|v| store(v));
            p.samples += samples;
        }

        /// The four-sample gradient of the scalar `Grid::gradient_in` for the lanes in `mbits`: eight
        /// lanes at once where all of those are away from the border, else lane by lane through the
        /// scalar code.
        #[target_feature(enable = $features)]
        fn gradient<T: PacketVoxel>(
            g: &Grid<'_, T>,
            i: __m256i,
            base: [__m256i; 3],
            f: [__m256; 3],
            c: [__m256; 3],
            bmax: [i32; 3],
            mbits: i32,
        ) -> [__m256; 3] {
            let mut inner = _mm256_set1_epi32(-1);
            for a in 0..3 {
                // 1 ≤ base < base_max.
                inner =
                    _mm256_and_si256(inner, _mm256_cmpgt_epi32(base[a], _mm256_setzero_si256()));
                inner = _mm256_and_si256(
                    inner,
                    _mm256_cmpgt_epi32(_mm256_set1_epi32(bmax[a]), base[a]),
                );
            }
            let inner_bits = _mm256_movemask_ps(_mm256_castsi256_ps(inner));
            let (sy, sz) = (g.stride[1] as i32, g.stride[2] as i32);
            let at = |off: i32| trilinear(g, _mm256_add_epi32(i, _mm256_set1_epi32(off)), f);
            let quarter = _mm256_set1_ps(0.25);
            let mut out = if mbits & inner_bits != 0 {
                let a = at(1 + sy + sz);
                let b = at(1 - sy - sz);
                let e = at(-1 + sy - sz);
                let ff = at(-1 - sy + sz);
                [
                    _mm256_mul_ps(
                        quarter,
                        _mm256_sub_ps(_mm256_sub_ps(_mm256_add_ps(a, b), e), ff),
                    ),
                    _mm256_mul_ps(
                        quarter,
                        _mm256_sub_ps(_mm256_add_ps(_mm256_sub_ps(a, b), e), ff),
                    ),
                    _mm256_mul_ps(
                        quarter,
                        _mm256_add_ps(_mm256_sub_ps(_mm256_sub_ps(a, b), e), ff),
                    ),
                ]
            } else {
                [_mm256_setzero_ps(); 3]
            };
            let border = mbits & !inner_bits;
            if border != 0 {
                let (bx, by, bz) = (store_i(base[0]), store_i(base[1]), store_i(base[2]));
                let (fx, fy, fz) = (store(f[0]), store(f[1]), store(f[2]));
                let (cx, cy, cz) = (store(c[0]), store(c[1]), store(c[2]));
                let mut res = [store(out[0]), store(out[1]), store(out[2])];
                for lane in 0..LANES {
                    if border & (1 << lane) != 0 {
                        let cell = CellPos {
                            base: [bx[lane] as usize, by[lane] as usize, bz[lane] as usize],
                            f: [fx[lane], fy[lane], fz[lane]],
                        };
                        let gr = g.gradient_in(cell, [cx[lane], cy[lane], cz[lane]]);
                        for a in 0..3 {
                            res[a][lane] = gr[a];
                        }
                    }
                }
                out = res.map(|r| load(&r));
            }
            out
        }
    };
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    kernels!("avx2");
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    kernels!("avx2,avx512f,avx512vl");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raycast::classify::Lut;
    use crate::volume::fclamp;
    use voltile_core::tf::{ControlPoint, TransferFunction};

    /// Rays through bright voxels beyond the first 2²⁹ elements of a volume the packets accept
    /// (more than 2³¹ bytes for f32): the packets read them (no zero fallback) and composite
    /// exactly as a brute-force march over the same samples. The volume is zero-allocated, so
    /// only the pages written and read cost memory.
    fn far_voxels<T: PacketVoxel + From<u8> + Default>() {
        let n = [1024usize, 1024, 520];
        let len = n[0] * n[1] * n[2];
        assert!(len > i32::MAX as usize / 4);
        let mut data = vec![T::default(); len];
        for z in 514..518 {
            for y in 598..606 {
                for x in 495..505 {
                    data[x + n[0] * (y + n[1] * z)] = T::from(200);
                }
            }
        }
        let stride = [1, n[0], n[0] * n[1]];
        let grid = Grid {
            data: &data,
            n,
            base_max: n.map(|v| v - 2),
            step: stride,
            stride,
            cmax: n.map(|v| (v - 1) as f32),
        };
        let cells_n = n.map(|v| (v - 1).div_ceil(crate::volume::MACRO_CELL));
        // Every cell must be sampled.
        let dist = vec![0u8; cells_n.iter().product()];
        assert!(Ctx::supported(&grid, &dist));
        let tf = TransferFunction::from_points(
            [0.0, 255.0],
            vec![
                ControlPoint {
                    value: 0.0,
                    rgba: [0.0, 0.0, 0.0, 0.0],
                },
                ControlPoint {
                    value: 255.0,
                    rgba: [1.0, 0.5, 0.25, 0.5],
                },
            ],
        );
        let lut = Lut::new(&tf, 1.0);
        let spec = [0.0f32; SPEC_N + 1];
        let ctx = Ctx {
            grid: &grid,
            dist: &dist,
            cells_n,
            dt: 0.5,
            lut: &lut,
            spec: &spec,
            inv_spacing: [1.0; 3],
            ka: 0.0,
            kd: 0.0,
            ks: 0.0,
            lim: 0.99,
            table_loads: false,
        };
        let mut p = Packet::default();
        for l in 0..LANES {
            p.o[0][l] = 490.0;
            p.o[1][l] = 599.0 + 0.7 * l as f32;
            p.o[2][l] = 515.3 + 0.1 * l as f32;
            p.d[0][l] = 1.0;
            p.inv_d = [[1.0; LANES], [f32::INFINITY; LANES], [f32::INFINITY; LANES]];
            p.t1[l] = 24.0;
            p.live[l] = true;
        }
        // Brute force: every sample k·dt < t1 composited front to back.
        let want: [[f32; 4]; LANES] = std::array::from_fn(|l| {
            let mut acc = [0.0f32; 4];
            let mut k = 0.0f32;
            while k * ctx.dt < p.t1[l] && acc[3] < ctx.lim {
                let t = k * ctx.dt;
                let c: [f32; 3] =
                    std::array::from_fn(|a| fclamp(p.o[a][l] + p.d[a][l] * t, grid.cmax[a]));
                let s = lut.rgba[lut.index(grid.sample(c))];
                let w = 1.0 - acc[3];
                for ch in 0..4 {
                    acc[ch] += w * s[ch];
                }
                k += 1.0;
            }
            acc
        });
        assert!(want.iter().all(|a| a[3] > 0.3), "{want:?}");
        // Both ways of reading the table: gathers per channel, and a load per lane.
        for table_loads in [false, true] {
            let ctx = Ctx { table_loads, ..ctx };
            for isa in crate::raycast::packet::builds() {
                let mut q = p;
                march(&ctx, &mut q, false, false, isa);
                for (l, w) in want.iter().enumerate() {
                    let got = [q.acc[0][l], q.acc[1][l], q.acc[2][l], q.acc[3][l]];
                    assert_eq!(&got, w, "{isa:?} lane {l}, table loads {table_loads}");
                }
            }
        }
    }

    #[test]
    fn packets_read_voxels_beyond_a_quarter_of_the_index_range() {
        far_voxels::<u8>();
        far_voxels::<u16>();
        far_voxels::<f32>();
    }
}
