//! Profiling driver for the fused 2D histogram and the gradient magnitude (not a benchmark
//! harness: see benches/peers.rs). `cargo run --release -p voltile-process --example prof_hist2d [reps]`
//! prints the median wall and CPU time per call on a 256³ u8 field.
#![allow(clippy::unwrap_used)]

use std::hint::black_box;
use std::time::Instant;
use voltile_core::{Dims, Spacing, Volume};
use voltile_process::{Hist2dOptions, gradient_magnitude, histogram_2d};

fn cpu() -> f64 {
    let mut ns = 0u64;
    if let Ok(dir) = std::fs::read_dir("/proc/self/task") {
        for e in dir.flatten() {
            if let Ok(s) = std::fs::read_to_string(e.path().join("schedstat")) {
                ns += s
                    .split_whitespace()
                    .next()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(0);
            }
        }
    }
    ns as f64 * 1e-9
}

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(15);
    let n = 256u64;
    let vol = Volume::<u8>::from_fn(Dims::new(n, n, n), |x, y, z| {
        let r =
            ((x as i64 - 100).pow(2) + (y as i64 - 140).pow(2) + (z as i64 - 128).pow(2)) as u64;
        ((r / 97 + (x * 3 + y * 5 + z * 7) % 13) % 207 + 49) as u8
    });
    let opts = Hist2dOptions {
        value_range: Some((49.0, 255.0)),
        grad_range: Some((0.0, 60.0)),
        ..Hist2dOptions::default()
    };
    let time = |name: &str, f: &dyn Fn()| {
        f();
        let mut w = Vec::new();
        let mut c = Vec::new();
        for _ in 0..reps {
            let (c0, t0) = (cpu(), Instant::now());
            f();
            w.push(t0.elapsed().as_secs_f64() * 1e3);
            c.push((cpu() - c0) * 1e3);
        }
        w.sort_by(f64::total_cmp);
        c.sort_by(f64::total_cmp);
        println!(
            "{name}: wall {:.2} ms, cpu {:.2} ms",
            w[reps / 2],
            c[reps / 2]
        );
    };
    time("hist2d", &|| {
        black_box(histogram_2d(&vol, &opts).expect("hist"));
    });
    time("gradient-magnitude", &|| {
        black_box(gradient_magnitude(&vol, Spacing::default(), u64::MAX).expect("grad"));
    });
}
