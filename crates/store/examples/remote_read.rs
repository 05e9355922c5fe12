//! Region reads from a local store against the same store read over HTTP from a second process
//! (`voltile serve`'s `/zarr/` export), for `bench/scale/remote-store.sh`, or from S3-compatible
//! object storage (an `s3://` URL, the AWS variables), for `bench/scale/s3-store.sh`.
//!
//! `remote_read <store dir> <http://host:port/zarr/> <dataset> [reads] [edge]`: `reads` boxes of
//! `edge`³ voxels at level 0 (default 24 and 128) at seeded random places, each read cold (the
//! chunk cache emptied first) from both stores in turn; then the whole of level 0 once from each.
//! Prints the medians (MB/s of region bytes) and the ratio remote / local, and checks that both
//! gave the same bytes.

#![allow(clippy::unwrap_used)]

use std::time::Instant;
use voltile_core::Region;
use voltile_store::Store;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        eprintln!(
            "usage: remote_read <store dir> <http://host:port/zarr/ or s3://bucket/prefix> <dataset> [reads] [edge]"
        );
        std::process::exit(2);
    }
    let local = Store::open(std::path::Path::new(&args[1])).unwrap();
    let token = std::env::var("VOLTILE_TOKEN").ok();
    let remote = Store::open_url(&args[2], token).unwrap();
    let name = &args[3];
    let reads: usize = args.get(4).map_or(24, |s| s.parse().unwrap());
    let edge: u64 = args.get(5).map_or(128, |s| s.parse().unwrap());
    let (l, r) = (local.dataset(name).unwrap(), remote.dataset(name).unwrap());
    let info = l.info().clone();
    let d = info.dims;
    let e = [edge.min(d.x), edge.min(d.y), edge.min(d.z)];
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = |n: u64| {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        if n == 0 { 0 } else { seed % n }
    };
    let boxes: Vec<Region> = (0..reads)
        .map(|_| {
            let min = [
                next(d.x - e[0] + 1),
                next(d.y - e[1] + 1),
                next(d.z - e[2] + 1),
            ];
            Region::new(min, [min[0] + e[0], min[1] + e[1], min[2] + e[2]])
        })
        .chain(std::iter::once(Region::new([0; 3], [d.x, d.y, d.z])))
        .collect();
    let bps = info.bytes_per_sample;
    let (mut lrate, mut rrate) = (Vec::new(), Vec::new());
    let mut whole = (0.0, 0.0);
    for (i, b) in boxes.iter().enumerate() {
        let n = b.voxels() as usize * bps;
        let (mut a, mut c) = (vec![0u8; n], vec![0u8; n]);
        local.clear_cache();
        let t = Instant::now();
        l.read_region_bytes(0, 0, b, &mut a).unwrap();
        let lt = t.elapsed().as_secs_f64();
        remote.clear_cache();
        let t = Instant::now();
        r.read_region_bytes(0, 0, b, &mut c).unwrap();
        let rt = t.elapsed().as_secs_f64();
        assert!(
            a == c,
            "{b}: the remote store's bytes differ from the local store's"
        );
        let (lm, rm) = (n as f64 / lt / 1e6, n as f64 / rt / 1e6);
        if i + 1 == boxes.len() {
            whole = (lm, rm);
        } else {
            lrate.push(lm);
            rrate.push(rm);
        }
    }
    let (lmed, rmed) = (median(lrate), median(rrate));
    println!(
        "dataset {name}: {}x{}x{} {}, chunks {:?}, {}",
        d.x, d.y, d.z, info.voxel_type, info.chunk, info.compression
    );
    let via = if args[2].starts_with("s3://") {
        "S3"
    } else {
        "HTTP"
    };
    println!("\n| read | local MB/s | {via} MB/s | {via} / local |\n|---|---:|---:|---:|");
    println!(
        "| {reads} boxes of {}x{}x{}, cold, median | {lmed:.0} | {rmed:.0} | {:.2} |",
        e[0],
        e[1],
        e[2],
        rmed / lmed
    );
    println!(
        "| whole level 0, cold | {:.0} | {:.0} | {:.2} |",
        whole.0,
        whole.1,
        whole.1 / whole.0
    );
}
