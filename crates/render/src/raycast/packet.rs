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
//! masks. Isosurfaces march the same way, each lane looking for the first pair of its own
//! samples on either side of the isovalue; the crossing is then refined and shaded per lane by
//! the scalar code.
//!
//! This file holds what the two halves share: the packet ([`Packet`]), what its lanes share
//! ([`Ctx`]), the voxel types it reads ([`PacketVoxel`]) and the kernel build ([`Isa`]). The
//! [`driver`] sets packets up from a window's pixels and finishes them; the [`kernels`] march
//! them.
//!
//! The lanes are lane-exact: each performs the IEEE operations of the scalar path in the same
//! order (no fused multiply-adds), so a lane's result is bit-identical to the scalar cast. A lane
//! also takes the samples at steps where only other lanes must sample; such a sample lies in a
//! macro cell whose value range has zero opacity (MIP: no value above the lane's maximum), so it
//! changes nothing, which keeps pixels independent of their packet (tiles and thread counts stay
//! bit-identical).
//!
//! The kernels are compiled twice from one source: for AVX2, and with AVX-512F/VL enabled as
//! well, which lets the same AVX2 intrinsics use 32 vector registers instead of 16 (fewer
//! spills; same operations, same results). The build is chosen at run time ([`detect`]), and an
//! [`Isa`] carries the `voltile_core::cpu` token that proves this CPU runs it, so safe code
//! cannot call a build the CPU lacks. `VOLTILE_NO_AVX2=1` forces the scalar path,
//! `VOLTILE_NO_AVX512=1` the AVX2 build.

// Elsewhere than on x86-64 only the types remain (no token exists there, so `detect()` is `None`).
#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

mod driver;
mod kernels;

pub(crate) use driver::render_packets;

use super::classify::{Lut, SPEC_N};
use crate::volume::{Grid, SampleValue, VolumeData};
use voltile_core::cpu;

/// Lanes per packet.
pub(crate) const LANES: usize = 8;

/// Largest segment end `t1 / dt` a lane may have: the sample index `k` steps by 1.0 in f32, which
/// stops being exact at 2²⁴ (half of that leaves room for the rounding of `t1 / dt`).
pub(crate) const MAX_K: f32 = (1u32 << 23) as f32;

/// Which build of the kernels runs, with the token of the run-time detection that proves this
/// CPU runs it (so an `Isa` exists only where its build may run). Both builds are the same AVX2
/// code; the second is compiled with AVX-512 enabled, so it may use 32 vector registers instead
/// of 16 (the composite loop keeps about 30 vectors live; the operations, hence the results, are
/// the same).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    Avx2(cpu::Avx2),
    Avx512(cpu::Avx512),
}

/// The packet build this CPU runs: AVX-512 where [`cpu::avx512`] allows it, else AVX2 where
/// [`cpu::avx2`] does, else `None` (packets cannot run; `VOLTILE_NO_AVX2=1`).
pub(crate) fn detect() -> Option<Isa> {
    cpu::avx512()
        .map(Isa::Avx512)
        .or_else(|| cpu::avx2().map(Isa::Avx2))
}

/// Every packet build this CPU runs (for tests that compare them): the detected one, and the
/// AVX2 build too on an AVX-512 CPU.
#[cfg(test)]
pub(crate) fn builds() -> Vec<Isa> {
    match detect() {
        Some(Isa::Avx512(t)) => vec![Isa::Avx2(t.avx2()), Isa::Avx512(t)],
        Some(isa) => vec![isa],
        None => vec![],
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
/// `PacketVoxel` for one voxel type: its kind and its `VolumeData` variant.
macro_rules! packet_voxel {
    ($t:ty, $kind:ident) => {
        impl PacketVoxel for $t {
            const KIND: Kind = Kind::$kind;
            fn slice(data: &VolumeData) -> Option<&[$t]> {
                match data {
                    VolumeData::$kind(d) => Some(d),
                    _ => None,
                }
            }
        }
    };
}
packet_voxel!(u8, U8);
packet_voxel!(u16, U16);
packet_voxel!(i16, I16);
packet_voxel!(f32, F32);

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
    /// Read the lookup table with one load per lane instead of a gather per channel
    /// ([`voltile_core::cpu::table_loads`]; the same values either way).
    pub table_loads: bool,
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
    /// Isosurface: each lane's last sample `(t, v)` so far (`prev_set`: there is one), carried
    /// from one volume's part to the next as the scalar walk carries it; and, once the lane met
    /// the surface, the samples on either side (`cross_t0`, `cross_v0`; `cross_t`) for the
    /// scalar bisection.
    pub prev_set: [bool; LANES],
    pub prev_t: [f32; LANES],
    pub prev_v: [f32; LANES],
    pub crossed: [bool; LANES],
    pub cross_t0: [f32; LANES],
    pub cross_v0: [f32; LANES],
    pub cross_t: [f32; LANES],
    /// Samples taken (trilinear lookups, gradients counting four), all lanes.
    pub samples: u64,
}
