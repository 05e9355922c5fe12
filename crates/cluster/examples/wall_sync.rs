//! The wall's sync overhead per frame, rendering excluded (`bench/run-wall.sh`): under
//! `mpirun -np N`, the frame loop's collectives without a render between them — the master's
//! broadcast of a scene-sized message, the swap barrier (every rank's report gathered at the
//! master, the verdict broadcast back), and the gather of the present reports — timed at the
//! master. Prints one JSON line: ranks, frames, median and 90th percentile milliseconds.
//!
//! ```text
//! mpirun -np 8 target/release/examples/wall_sync [FRAMES] [MESSAGE_BYTES]
//! ```

use std::time::{Duration, Instant};
use voltile_cluster::{Fabric, MpiFabric};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let frames: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(500);
    let message: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(4096);
    let fabric = MpiFabric::init()?;
    let timeout = Duration::from_secs(30);
    let report = vec![b'r'; 200];
    let mut times = Vec::with_capacity(frames);
    for i in 0..frames + 10 {
        let t0 = Instant::now();
        let mut msg = if fabric.rank() == 0 {
            vec![b's'; message]
        } else {
            Vec::new()
        };
        fabric.broadcast(&mut msg, timeout)?;
        assert_eq!(msg.len(), message, "the broadcast arrived whole");
        fabric.gather(&report, timeout)?;
        let mut verdict = if fabric.rank() == 0 {
            b"{\"failed\":null}".to_vec()
        } else {
            Vec::new()
        };
        fabric.broadcast(&mut verdict, timeout)?;
        fabric.gather(&report, timeout)?;
        // The first frames warm the transports up.
        if i >= 10 {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    fabric.first_failure(true)?;
    if fabric.rank() == 0 {
        times.sort_by(f64::total_cmp);
        let at = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
        println!(
            "{{\"ranks\": {}, \"frames\": {frames}, \"message_bytes\": {message}, \"median_ms\": {:.4}, \"p90_ms\": {:.4}}}",
            fabric.size(),
            at(0.5),
            at(0.9)
        );
    }
    Ok(())
}
