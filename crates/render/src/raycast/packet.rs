//! Packets of eight rays marched in lockstep with AVX2: compositing (u8, u16, i16 and f32
//! volumes, 1D and 2D transfer functions, shaded or not) and maximum intensity projection. The
//! rays of neighbouring pixels share the sample index `k` (every sample sits at `t = k·dt` from
//! its ray's origin), so one step handles the eight samples at `k`: eight positions, eight macro
//! cells, one "must sample" test for the packet (any lane in a cell that must be sampled) and,
//! when no lane is, one jump for the packet (the smallest of the lanes' safe skips across their
//! empty cubes). A step that samples does it for every lane still in its segment: trilinear
//! interpolation from four 32-bit gathers (for 8- and 16-bit data a gather at a voxel's address
//! yields voxels x and x + 1; f32 takes two per row), the lookup table by gathers, the
//! four-sample gradient and Blinn-Phong eight-wide, and front-to-back compositing under per-lane
//! masks. The caller (`raycast::packet_block`) sets the lanes up and marches a ray with a lens
//! in rounds, one volume per round.
//!
//! The lanes are lane-exact: each performs the IEEE operations of the scalar path in the same
//! order (no fused multiply-adds), so a lane's result is bit-identical to the scalar cast. A lane
//! also takes the samples at steps where only other lanes must sample; such a sample lies in a
//! macro cell whose value range has zero opacity (MIP: no value above the lane's maximum), so it
//! changes nothing, which keeps pixels independent of their packet (tiles and thread counts stay
//! bit-identical).
//!
//! The kernels are compiled twice from one source (`kernels!`): for AVX2, and with AVX-512F/VL
//! enabled as well, which lets the same AVX2 intrinsics use 32 vector registers instead of 16
//! (fewer spills; same operations, same results). The build is chosen at run time ([`detect`]).
//!
//! This is the render crate's one `unsafe` exception: the gathers take raw pointers (their
//! indices are clamped into the slice first, so every read is in bounds whatever the inputs),
//! two stores write whole local arrays, and the `#[target_feature]` entries are called only after
//! a run-time CPU check. `VOLTILE_NO_AVX2=1` forces the scalar path, `VOLTILE_NO_AVX512=1` the
//! AVX2 build.

// Elsewhere than on x86-64 only the types remain (`available()` is false there).
#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

use super::{Lut, SPEC_N};
use crate::volume::{CellPos, Grid, SampleValue, VolumeData};
#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// A packet jumps over empty cells only when every lane is at least this many macro cells from
/// a cell that must be sampled (256³ bench, one thread: 1 → 106, 2 → 97, 3 → 92, 4 → 97 ms).
const PACKET_JUMP: i32 = 3;

/// Lanes per packet.
pub(crate) const LANES: usize = 8;

/// Largest segment end `t1 / dt` a lane may have: the sample index `k` steps by 1.0 in f32, which
/// stops being exact at 2²⁴ (half of that leaves room for the rounding of `t1 / dt`).
pub(crate) const MAX_K: f32 = (1u32 << 23) as f32;

/// Whether packets can run here: x86-64 with AVX2, not switched off by `VOLTILE_NO_AVX2`.
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::env::var_os("VOLTILE_NO_AVX2").is_none()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Which build of the kernels runs. Both are the same AVX2 code; the second is compiled with
/// AVX-512 enabled, so it may use 32 vector registers instead of 16 (the composite loop keeps
/// about 30 vectors live; the operations, hence the results, are the same).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    Avx2,
    Avx512,
}

/// The packet build this CPU runs, `None` when packets cannot run ([`available`] is false).
/// `VOLTILE_NO_AVX512=1` keeps the AVX2 build on a CPU that has them ([`has_avx512`]).
pub(crate) fn detect() -> Option<Isa> {
    if !available() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        if has_avx512() && std::env::var_os("VOLTILE_NO_AVX512").is_none() {
            return Some(Isa::Avx512);
        }
    }
    Some(Isa::Avx2)
}

/// Whether this CPU has every feature the AVX-512 build enables: AVX-512F and VL, and FMA and
/// F16C, which rustc's `avx512f` implies (the kernels use no FMA, so the results stay those of
/// the AVX2 build).
pub(crate) fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512vl")
            && std::is_x86_feature_detected!("fma")
            && std::is_x86_feature_detected!("f16c")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// How the packet code reads a voxel type.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    U8,
    U16,
    I16,
    F32,
}

/// The voxel types the packets sample.
pub(crate) trait PacketVoxel: SampleValue {
    const KIND: Kind;
    /// The samples of `data` when they have this type.
    fn slice(data: &VolumeData) -> Option<&[Self]>;
}
impl PacketVoxel for u8 {
    const KIND: Kind = Kind::U8;
    fn slice(data: &VolumeData) -> Option<&[u8]> {
        match data {
            VolumeData::U8(d) => Some(d),
            _ => None,
        }
    }
}
impl PacketVoxel for u16 {
    const KIND: Kind = Kind::U16;
    fn slice(data: &VolumeData) -> Option<&[u16]> {
        match data {
            VolumeData::U16(d) => Some(d),
            _ => None,
        }
    }
}
impl PacketVoxel for i16 {
    const KIND: Kind = Kind::I16;
    fn slice(data: &VolumeData) -> Option<&[i16]> {
        match data {
            VolumeData::I16(d) => Some(d),
            _ => None,
        }
    }
}
impl PacketVoxel for f32 {
    const KIND: Kind = Kind::F32;
    fn slice(data: &VolumeData) -> Option<&[f32]> {
        match data {
            VolumeData::F32(d) => Some(d),
            _ => None,
        }
    }
}

/// What the lanes share: the volume, its macro-cell distances, the table, lighting constants.
pub(crate) struct Ctx<'a, T> {
    pub grid: &'a Grid<'a, T>,
    /// Chebyshev distance to the nearest cell that must be sampled, per macro cell.
    pub dist: &'a [u8],
    pub cells_n: [usize; 3],
    pub dt: f32,
    pub lut: &'a Lut,
    pub spec: &'a [f32; SPEC_N + 1],
    pub inv_spacing: [f32; 3],
    pub ka: f32,
    pub kd: f32,
    pub ks: f32,
    /// Early-termination opacity.
    pub lim: f32,
}

impl<T: PacketVoxel> Ctx<'_, T> {
    /// Whether the packet code handles this volume (otherwise every ray goes the scalar way):
    /// at least two voxels along x (the voxel-pair gathers), every index within `i32`.
    pub(crate) fn supported(grid: &Grid<'_, T>, dist: &[u8]) -> bool {
        let len = grid.data.len();
        let reach = 4 + grid.step[1] + grid.step[2];
        grid.step[0] == 1
            && len >= reach
            && len < i32::MAX as usize / 2
            && dist.len() >= 4
            && dist.len() < i32::MAX as usize
    }
}

/// Eight rays (unused lanes are not live), in the volume's voxel coordinates.
#[derive(Clone, Copy, Default)]
pub(crate) struct Packet {
    pub o: [[f32; LANES]; 3],
    pub d: [[f32; LANES]; 3],
    pub inv_d: [[f32; LANES]; 3],
    /// First sample index of each lane's segment, and the segment's end `t1` (samples with
    /// `k ≥ k0` and `k·dt < t1`).
    pub k0: [f32; LANES],
    pub t1: [f32; LANES],
    /// Still accumulating (cleared when the opacity reaches the limit).
    pub live: [bool; LANES],
    /// Premultiplied RGBA per lane.
    pub acc: [[f32; LANES]; 4],
    /// Towards the light and the half vector (shaded).
    pub l: [[f32; LANES]; 3],
    pub h: [[f32; LANES]; 3],
    /// Maximum intensity projection: the largest sample so far per lane.
    pub max: [f32; LANES],
    /// Samples taken (trilinear lookups, gradients counting four), all lanes.
    pub samples: u64,
}

/// Marches the packet's live lanes through their segments. Call only when [`available`] and
/// [`Ctx::supported`] said yes, with every live lane's `t1 / dt` below [`MAX_K`] (else the loop
/// may not end; `FramePrep::new` refuses cameras that far away).
pub(crate) fn march<T: PacketVoxel>(
    ctx: &Ctx<'_, T>,
    p: &mut Packet,
    shade: bool,
    two_d: bool,
    isa: Isa,
) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: callers check `available()`, so this CPU executes AVX2 instructions; the
        // function has no other precondition (its gathers clamp their indices into the slices).
        // Unsafe only because it is a `#[target_feature]` function called from baseline code;
        // measured reason in ARCHITECTURE.md (composite frames ≈ 2× cheaper in CPU time).
        // With `Isa::Avx512` callers also checked every feature of that build (`detect()`,
        // `has_avx512`).
        #[allow(unsafe_code)]
        unsafe {
            match (isa, shade, two_d) {
                (Isa::Avx2, true, true) => avx2::composite::<T, true, true>(ctx, p),
                (Isa::Avx2, true, false) => avx2::composite::<T, true, false>(ctx, p),
                (Isa::Avx2, false, true) => avx2::composite::<T, false, true>(ctx, p),
                (Isa::Avx2, false, false) => avx2::composite::<T, false, false>(ctx, p),
                (Isa::Avx512, true, true) => avx512::composite::<T, true, true>(ctx, p),
                (Isa::Avx512, true, false) => avx512::composite::<T, true, false>(ctx, p),
                (Isa::Avx512, false, true) => avx512::composite::<T, false, true>(ctx, p),
                (Isa::Avx512, false, false) => avx512::composite::<T, false, false>(ctx, p),
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (ctx, p, shade, two_d, isa);
        unreachable!("packets are x86-64 only; available() is false elsewhere")
    }
}

/// Maximum intensity projection over the live lanes' segments: `p.max` per lane becomes the
/// largest of it and the samples (a cell is sampled when some lane's cell holds data above that
/// lane's maximum; an extra sample cannot exceed its lane's maximum, so it changes nothing).
/// Call only as [`march`]; `minmax` is the volume's
/// macro-cell min / max.
pub(crate) fn march_mip<T: PacketVoxel>(
    ctx: &Ctx<'_, T>,
    minmax: &[[f32; 2]],
    p: &mut Packet,
    isa: Isa,
) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: as in `march`: the CPU has AVX2 (callers check `available()`, and for
        // `Isa::Avx512` every feature of that build through `detect()`); nothing else is
        // required.
        #[allow(unsafe_code)]
        unsafe {
            match isa {
                Isa::Avx2 => avx2::mip(ctx, minmax, p),
                Isa::Avx512 => avx512::mip(ctx, minmax, p),
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (ctx, minmax, p, isa);
        unreachable!("packets are x86-64 only; available() is false elsewhere")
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

        /// The first sample index any lane may need when every valid lane leaves the empty cube of
        /// cells `[ci − r + 1, ci + r − 1]` around its cell (its macro-cell distance `r` ≥ 1; the
        /// scalar walk's exit formula) and the pending lanes that have not started yet start at `k0`.
        /// Out-of-range exits give a small index, i.e. a single step.
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        #[inline]
        fn jump_target(
            o: &[__m256; 3],
            inv_d: &[__m256; 3],
            dpos: &[__m256; 3],
            dneg: &[__m256; 3],
            ci: [__m256i; 3],
            r: __m256i,
            k0: __m256,
            pending: __m256,
            valid: __m256,
            inv_dt: f32,
        ) -> f32 {
            let one = _mm256_set1_ps(1.0);
            let inf = _mm256_set1_ps(f32::INFINITY);
            let cs = _mm256_set1_ps(crate::volume::MACRO_CELL as f32);
            let rf = _mm256_cvtepi32_ps(r);
            let mut exit = inf;
            for a in 0..3 {
                let cf = _mm256_cvtepi32_ps(ci[a]);
                let fwd = _mm256_mul_ps(_mm256_add_ps(cf, rf), cs);
                let back = _mm256_mul_ps(_mm256_sub_ps(_mm256_add_ps(cf, one), rf), cs);
                let e_fwd = _mm256_mul_ps(_mm256_sub_ps(fwd, o[a]), inv_d[a]);
                let e_back = _mm256_mul_ps(_mm256_sub_ps(back, o[a]), inv_d[a]);
                let e = _mm256_blendv_ps(_mm256_blendv_ps(inf, e_back, dneg[a]), e_fwd, dpos[a]);
                exit = _mm256_min_ps(exit, e);
            }
            // fast_ceil(exit / dt).
            let x = _mm256_mul_ps(exit, _mm256_set1_ps(inv_dt));
            let xi = _mm256_cvtepi32_ps(_mm256_cvttps_epi32(x));
            let kn = _mm256_blendv_ps(
                xi,
                _mm256_add_ps(xi, one),
                _mm256_cmp_ps::<_CMP_LT_OQ>(xi, x),
            );
            hmin(_mm256_blendv_ps(
                _mm256_blendv_ps(inf, k0, pending),
                kn,
                valid,
            ))
        }

        /// Smallest lane.
        #[target_feature(enable = $features)]
        fn hmin(v: __m256) -> f32 {
            let m = _mm_min_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
            let m = _mm_min_ps(m, _mm_movehl_ps(m, m));
            let m = _mm_min_ss(m, _mm_shuffle_ps::<1>(m, m));
            _mm_cvtss_f32(m)
        }

        #[target_feature(enable = $features)]
        pub(super) fn mip<T: PacketVoxel>(ctx: &Ctx<'_, T>, minmax: &[[f32; 2]], p: &mut Packet) {
            let g = ctx.grid;
            let cell_max = minmax.as_flattened();
            let dt = ctx.dt;
            let inv_dt = 1.0 / dt;
            let zero = _mm256_setzero_ps();
            let inf = _mm256_set1_ps(f32::INFINITY);
            let o = p.o.map(|a| load(&a));
            let d = p.d.map(|a| load(&a));
            let inv_d = p.inv_d.map(|a| load(&a));
            let dpos = d.map(|v| _mm256_cmp_ps::<_CMP_GT_OQ>(v, zero));
            let dneg = d.map(|v| _mm256_cmp_ps::<_CMP_LT_OQ>(v, zero));
            let k0 = load(&p.k0);
            let t1 = load(&p.t1);
            let live_bits: [f32; LANES] = std::array::from_fn(|i| {
                if p.live[i] {
                    f32::from_bits(u32::MAX)
                } else {
                    0.0
                }
            });
            let live = load(&live_bits);
            let mut max = load(&p.max);
            let cmax = g.cmax.map(|v| _mm256_set1_ps(v));
            let bmax = g.base_max.map(|m| _mm256_set1_epi32(m as i32));
            let stride1 = _mm256_set1_epi32(g.stride[1] as i32);
            let stride2 = _mm256_set1_epi32(g.stride[2] as i32);
            let cn = ctx.cells_n.map(|c| c as i32);
            let cell_last = cn.map(|c| _mm256_set1_epi32(c - 1));
            let (cs1, cs2) = (_mm256_set1_epi32(cn[0]), _mm256_set1_epi32(cn[0] * cn[1]));
            let inv_cell = _mm256_set1_ps(1.0 / crate::volume::MACRO_CELL as f32);
            let mut samples = 0u64;
            let mut k = hmin(_mm256_blendv_ps(inf, k0, live));
            while k.is_finite() {
                let t = k * dt;
                let tv = _mm256_set1_ps(t);
                let pending = _mm256_and_ps(live, _mm256_cmp_ps::<_CMP_LT_OQ>(tv, t1));
                if _mm256_movemask_ps(pending) == 0 {
                    break;
                }
                let valid =
                    _mm256_and_ps(pending, _mm256_cmp_ps::<_CMP_GE_OQ>(_mm256_set1_ps(k), k0));
                if _mm256_movemask_ps(valid) == 0 {
                    let next = hmin(_mm256_blendv_ps(inf, k0, pending));
                    if !(next > k) {
                        break;
                    }
                    k = next;
                    continue;
                }
                let c: [__m256; 3] = std::array::from_fn(|a| {
                    fclamp(_mm256_add_ps(o[a], _mm256_mul_ps(d[a], tv)), cmax[a])
                });
                let ci: [__m256i; 3] = std::array::from_fn(|a| {
                    _mm256_min_epi32(
                        _mm256_cvttps_epi32(_mm256_mul_ps(c[a], inv_cell)),
                        cell_last[a],
                    )
                });
                let cell = _mm256_add_epi32(
                    ci[0],
                    _mm256_add_epi32(
                        _mm256_mullo_epi32(ci[1], cs1),
                        _mm256_mullo_epi32(ci[2], cs2),
                    ),
                );
                // The scalar walk's skip: distance 0 but no value above the lane's maximum → 1.
                let r = gather_u8(ctx.dist, cell);
                let data = _mm256_cmpeq_epi32(r, _mm256_setzero_si256());
                let top = gather_f32(
                    cell_max,
                    _mm256_add_epi32(_mm256_slli_epi32::<1>(cell), _mm256_set1_epi32(1)),
                );
                let above = _mm256_cmp_ps::<_CMP_NLE_UQ>(top, max);
                let busy = _mm256_and_ps(_mm256_and_ps(valid, _mm256_castsi256_ps(data)), above);
                if _mm256_movemask_ps(busy) == 0 {
                    let r = _mm256_blendv_epi8(r, _mm256_set1_epi32(1), data);
                    let near = _mm256_and_ps(
                        valid,
                        _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(PACKET_JUMP), r)),
                    );
                    if _mm256_movemask_ps(near) != 0 {
                        k += 1.0;
                        continue;
                    }
                    let next =
                        jump_target(&o, &inv_d, &dpos, &dneg, ci, r, k0, pending, valid, inv_dt)
                            .max(k + 1.0);
                    if !(next > k) {
                        break;
                    }
                    k = next;
                    continue;
                }
                let (xi, fx) = base_frac(c[0], bmax[0]);
                let (yi, fy) = base_frac(c[1], bmax[1]);
                let (zi, fz) = base_frac(c[2], bmax[2]);
                let i = _mm256_add_epi32(
                    xi,
                    _mm256_add_epi32(
                        _mm256_mullo_epi32(yi, stride1),
                        _mm256_mullo_epi32(zi, stride2),
                    ),
                );
                let v = trilinear(g, i, [fx, fy, fz]);
                samples += _mm256_movemask_ps(valid).count_ones() as u64;
                let up = _mm256_and_ps(valid, _mm256_cmp_ps::<_CMP_GT_OQ>(v, max));
                max = _mm256_blendv_ps(max, v, up);
                k += 1.0;
            }
            p.max = store(max);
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
            let dt = ctx.dt;
            let inv_dt = 1.0 / dt;
            let zero = _mm256_setzero_ps();
            let one = _mm256_set1_ps(1.0);
            let inf = _mm256_set1_ps(f32::INFINITY);
            let o = p.o.map(|a| load(&a));
            let d = p.d.map(|a| load(&a));
            let inv_d = p.inv_d.map(|a| load(&a));
            let dpos = d.map(|v| _mm256_cmp_ps::<_CMP_GT_OQ>(v, zero));
            let dneg = d.map(|v| _mm256_cmp_ps::<_CMP_LT_OQ>(v, zero));
            let k0 = load(&p.k0);
            let t1 = load(&p.t1);
            let live_bits: [f32; LANES] = std::array::from_fn(|i| {
                if p.live[i] {
                    f32::from_bits(u32::MAX)
                } else {
                    0.0
                }
            });
            let mut live = load(&live_bits);
            let mut acc = p.acc.map(|a| load(&a));
            let (l, h) = (p.l.map(|a| load(&a)), p.h.map(|a| load(&a)));
            let cmax = g.cmax.map(|v| _mm256_set1_ps(v));
            let bmax = g.base_max.map(|m| _mm256_set1_epi32(m as i32));
            let bmax_i = g.base_max.map(|m| m as i32);
            let stride1 = _mm256_set1_epi32(g.stride[1] as i32);
            let stride2 = _mm256_set1_epi32(g.stride[2] as i32);
            let cn = ctx.cells_n.map(|c| c as i32);
            let cell_last = cn.map(|c| _mm256_set1_epi32(c - 1));
            let (cs1, cs2) = (_mm256_set1_epi32(cn[0]), _mm256_set1_epi32(cn[0] * cn[1]));
            let inv_cell = _mm256_set1_ps(1.0 / crate::volume::MACRO_CELL as f32);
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
            let mut k = hmin(_mm256_blendv_ps(inf, k0, live));
            while k.is_finite() {
                let t = k * dt;
                let tv = _mm256_set1_ps(t);
                let pending = _mm256_and_ps(live, _mm256_cmp_ps::<_CMP_LT_OQ>(tv, t1));
                if _mm256_movemask_ps(pending) == 0 {
                    break;
                }
                let kv = _mm256_set1_ps(k);
                let valid = _mm256_and_ps(pending, _mm256_cmp_ps::<_CMP_GE_OQ>(kv, k0));
                if _mm256_movemask_ps(valid) == 0 {
                    // Only lanes that start later: go to the first of their starts.
                    let next = hmin(_mm256_blendv_ps(inf, k0, pending));
                    if !(next > k) {
                        break;
                    }
                    k = next;
                    continue;
                }
                // Sample positions (clamped to the grid) and their macro cells.
                let c: [__m256; 3] = std::array::from_fn(|a| {
                    fclamp(_mm256_add_ps(o[a], _mm256_mul_ps(d[a], tv)), cmax[a])
                });
                let ci: [__m256i; 3] = std::array::from_fn(|a| {
                    _mm256_min_epi32(
                        _mm256_cvttps_epi32(_mm256_mul_ps(c[a], inv_cell)),
                        cell_last[a],
                    )
                });
                let cell = _mm256_add_epi32(
                    ci[0],
                    _mm256_add_epi32(
                        _mm256_mullo_epi32(ci[1], cs1),
                        _mm256_mullo_epi32(ci[2], cs2),
                    ),
                );
                let r = gather_u8(ctx.dist, cell);
                let busy = _mm256_and_ps(
                    valid,
                    _mm256_castsi256_ps(_mm256_cmpeq_epi32(r, _mm256_setzero_si256())),
                );
                if _mm256_movemask_ps(busy) == 0 {
                    // No lane must sample here: jump to the first sample any lane may need, each valid
                    // lane leaving the empty cube of cells [ci − r + 1, ci + r − 1] around its cell
                    // (its macro-cell distance r ≥ 1), each later lane starting at its k0.
                    // Next to data (some lane less than PACKET_JUMP cells from a cell to sample) a jump
                    // would skip one or two samples at the end of a long dependency chain (position,
                    // cell, distance, exit, minimum over the lanes); testing the next sample is cheaper
                    // because its position does not wait for this step's loads.
                    let near = _mm256_and_ps(
                        valid,
                        _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(PACKET_JUMP), r)),
                    );
                    if _mm256_movemask_ps(near) != 0 {
                        k += 1.0;
                        continue;
                    }
                    let next =
                        jump_target(&o, &inv_d, &dpos, &dneg, ci, r, k0, pending, valid, inv_dt)
                            .max(k + 1.0);
                    if !(next > k) {
                        break;
                    }
                    k = next;
                    continue;
                }

                // Sample every valid lane at k.
                let (xi, fx) = base_frac(c[0], bmax[0]);
                let (yi, fy) = base_frac(c[1], bmax[1]);
                let (zi, fz) = base_frac(c[2], bmax[2]);
                let i = _mm256_add_epi32(
                    xi,
                    _mm256_add_epi32(
                        _mm256_mullo_epi32(yi, stride1),
                        _mm256_mullo_epi32(zi, stride2),
                    ),
                );
                let v = trilinear(g, i, [fx, fy, fz]);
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
                        grad = gradient(g, i, [xi, yi, zi], [fx, fy, fz], c, bmax_i, mbits);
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
                let v4 = _mm256_slli_epi32::<2>(_mm256_add_epi32(row, vi));
                let s: [__m256; 4] = std::array::from_fn(|ch| {
                    gather_f32(rgba, _mm256_add_epi32(v4, _mm256_set1_epi32(ch as i32)))
                });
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
                            gradient(g, i, [xi, yi, zi], [fx, fy, fz], c, bmax_i, mbits)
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
            let live_out = _mm256_movemask_ps(live);
            for (i, lv) in p.live.iter_mut().enumerate() {
                *lv = live_out & (1 << i) != 0;
            }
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
        let mut builds = vec![];
        if let Some(isa) = detect() {
            builds.push(isa);
            if isa == Isa::Avx512 {
                builds.push(Isa::Avx2);
            }
        }
        for isa in builds {
            let mut q = p;
            march(&ctx, &mut q, false, false, isa);
            for (l, w) in want.iter().enumerate() {
                let got = [q.acc[0][l], q.acc[1][l], q.acc[2][l], q.acc[3][l]];
                assert_eq!(&got, w, "{isa:?} lane {l}");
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
