//! Timing probe (ignored; run with `cargo test --release -p voltile-process --test
//! crop_timing -- --ignored --nocapture`): the one-threaded row-append crop vs `crop`,
//! interleaved call by call so both see the same load. Prints; asserts nothing about time.

#![allow(clippy::unwrap_used)]

use std::hint::black_box;
use std::time::Instant;
use voltile_core::{Dims, Region, Volume};
use voltile_process::crop;

/// The one-threaded row-append crop (the previous path below 32 MiB), as the reference.
fn serial(vol: &Volume<u8>, r: &Region) -> Vec<u8> {
    let (d, rd) = (vol.dims(), r.dims());
    let mut out = Vec::with_capacity(rd.voxels() as usize);
    for z in r.min[2]..r.max[2] {
        for y in r.min[1]..r.max[1] {
            let s = d.index(r.min[0], y, z);
            out.extend_from_slice(&vol.data()[s..s + rd.x as usize]);
        }
    }
    out
}

#[test]
#[ignore]
fn crop_one_vs_two_threads() {
    for n in [64u64, 96, 128, 160, 192, 224, 256, 384, 512] {
        let d = Dims::new(n, n, n);
        let vol: Volume<u8> = Volume::from_fn(d, |x, y, z| (x ^ y ^ z) as u8);
        let (q, h) = (n / 4, n / 2);
        let r = Region::new([q + 1, q + 3, q - 1], [q + 1 + h, q + 3 + h, q - 1 + h]);
        let reps = (400_000_000 / (h * h * h)).clamp(20, 2000) as usize;
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for i in 0..reps {
            // Alternate which goes first, so neither always finds the other's lines in cache.
            for first in [i % 2 == 0, i % 2 != 0] {
                let t = Instant::now();
                if first {
                    black_box(serial(&vol, &r));
                    a.push(t.elapsed().as_secs_f64() * 1e3);
                } else {
                    black_box(crop(&vol, &r).unwrap());
                    b.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        a.sort_by(f64::total_cmp);
        b.sort_by(f64::total_cmp);
        let q = |v: &[f64], f: f64| v[((v.len() - 1) as f64 * f) as usize];
        println!(
            "region {h}^3 ({} KiB): row-append min/p25/med {:.3}/{:.3}/{:.3} ms, crop {:.3}/{:.3}/{:.3} ms",
            h * h * h / 1024,
            q(&a, 0.0),
            q(&a, 0.25),
            q(&a, 0.5),
            q(&b, 0.0),
            q(&b, 0.25),
            q(&b, 0.5)
        );
    }
}
