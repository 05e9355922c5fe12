//! Side-by-side benchmark, Voltile half (run by bench/run-render.sh, which then runs the VTK half
//! in bench/render/peers.py on the same data).
//!
//! Each *case* is a volume, a transfer function and a camera path at 1024×768, 1 sample per voxel
//! (sample distance 1.0 world units at unit spacing):
//! - `orbit`: the deterministic "blobs" volume (256³ and 512³ u8, 512³ f32) seen whole from
//!   2.2 sides away, turning 2° a frame;
//! - `zoom-out` / `zoom-in`: the volume filling the whole frame, the camera just outside it or
//!   inside it (blobs 256³ u8 and the CT head phantom at 256² × 108 i16; the bench checks that
//!   every edge pixel's ray meets the volume).
//!
//! For every case it writes the volume as a raw file and `case-KEY.json` (volume, transfer
//! function, every camera) for the peer script, then times full quality unshaded and shaded
//! (orbit cases also interactive quality, the renderer's working set, and the PSNR against a
//! reference at 8 samples per voxel). Prints one JSON object per case on stdout and what it ran
//! on (`voltile_core::cpu::Machine`) on stderr and in `machine.json`.
//!
//! `cargo bench -p voltile-render --bench peers -- [--sizes 256,512] [--frames 5] [--out DIR]
//! [--only WORD,...]` (`--only`: the cases whose key contains one of the words).
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::time::Instant;
use voltile_core::camera::{Camera, Vec3};
use voltile_core::cpu::{self, Machine};
use voltile_core::tf::{ControlPoint, TransferFunction};
use voltile_core::{AnyVolume, Dims};
use voltile_render::*;

#[path = "../examples/common/mod.rs"]
mod common;

const W: u32 = 1024;
const H: u32 = 768;
const FOVY: f64 = 45.0;
/// The quality used while the user interacts.
const INTERACTIVE: Quality = Quality {
    image_scale: 0.35,
    samples_per_voxel: 0.5,
};

fn blobs_tf() -> TransferFunction {
    let p = |value: f64, rgba: [f32; 4]| ControlPoint { value, rgba };
    TransferFunction::from_points(
        [0.0, 255.0],
        vec![
            p(0.0, [0.0, 0.0, 0.0, 0.0]),
            p(60.0, [0.2, 0.3, 0.9, 0.0]),
            p(90.0, [0.3, 0.6, 1.0, 0.03]),
            p(150.0, [1.0, 0.5, 0.1, 0.15]),
            p(255.0, [1.0, 1.0, 0.9, 0.5]),
        ],
    )
}

/// Which camera path.
#[derive(Clone, Copy, PartialEq)]
enum Path3 {
    Orbit,
    ZoomOutside,
    ZoomInside,
}

impl Path3 {
    fn key(self) -> &'static str {
        match self {
            Path3::Orbit => "orbit",
            Path3::ZoomOutside => "zoom-out",
            Path3::ZoomInside => "zoom-in",
        }
    }
    fn title(self) -> &'static str {
        match self {
            Path3::Orbit => "whole volume",
            Path3::ZoomOutside => "zoomed in, camera outside",
            Path3::ZoomInside => "zoomed in, camera inside",
        }
    }
}

/// Where a volume's cameras look from: the first frame's azimuth and the elevation (degrees,
/// as in [`Camera::orbit`]), and the eye's distance from the centre when zoomed in from outside
/// and from inside, in units of the volume's largest side.
#[derive(Clone, Copy)]
struct Viewpoint {
    azimuth: f64,
    elevation: f64,
    outside: f64,
    inside: f64,
}

/// Frame `i` of a path around the centre `c` of a volume whose largest side is `n`, turning
/// 2° a frame. `Orbit`: the whole volume from 2.2 n away; the zoomed paths look at the centre
/// from `outside` / `inside`.
fn camera(path: Path3, from: Viewpoint, c: Vec3, n: f64, i: usize) -> Camera {
    let az = from.azimuth + i as f64 * 2.0;
    let distance = match path {
        Path3::Orbit => 2.2,
        Path3::ZoomOutside => from.outside,
        Path3::ZoomInside => from.inside,
    };
    Camera::orbit(c, distance * n, az, from.elevation)
}

/// Whether the rays through every edge pixel of the frame meet the volume's box.
fn fills_frame(vol: &RenderVolume, cam: &Camera) -> bool {
    let (lo, hi) = vol.bounds();
    let basis = cam.basis().unwrap();
    let frustum = cam.frustum(W as f64 / H as f64);
    let hits = |fx: f64, fy: f64| {
        let (o, d) = cam.ray(&basis, &frustum, fx, fy);
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for k in 0..3 {
            let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        t0 < t1
    };
    (0..=64).all(|i| {
        let f = i as f64 / 64.0;
        hits(f, 0.0) && hits(f, 1.0) && hits(0.0, f) && hits(1.0, f)
    })
}

fn rss_kib(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// PSNR over RGB of the pixels where either image is not black background (the volume's
/// footprint), the honest figure for a mostly empty frame.
fn psnr_foreground(a: &Frame, b: &Frame) -> f64 {
    let (mut se, mut count) = (0.0f64, 0usize);
    for (p, q) in a.pixels.chunks_exact(4).zip(b.pixels.chunks_exact(4)) {
        if p[..3] == [0, 0, 0] && q[..3] == [0, 0, 0] {
            continue;
        }
        se += (0..3)
            .map(|k| (p[k] as f64 - q[k] as f64).powi(2))
            .sum::<f64>();
        count += 3;
    }
    let mse = se / count.max(1) as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

/// A timed mode: (median wall seconds, CPU seconds per frame, samples per frame, first frame).
struct Timed {
    wall: f64,
    cpu: f64,
    samples: u64,
    first: Frame,
}

fn render_one(vol: &RenderVolume, s: &RenderSettings, cam: &Camera) -> Frame {
    let scene = Scene {
        context: vol,
        lens: None,
        settings: s.clone(),
    };
    render(&scene, &View::new(*cam, W, H)).expect("render")
}

/// One warm-up frame (`cams[0]`, also the image kept), then one timed frame per further camera.
fn time_frames(vol: &RenderVolume, s: &RenderSettings, cams: &[Camera]) -> Timed {
    let first = render_one(vol, s, &cams[0]);
    let scene = Scene {
        context: vol,
        lens: None,
        settings: s.clone(),
    };
    let mut times = Vec::new();
    let mut samples = 0;
    let c0 = common::cpu_seconds();
    for cam in &cams[1..] {
        let t = Instant::now();
        let f = render(&scene, &View::new(*cam, W, H)).expect("render");
        times.push(t.elapsed().as_secs_f64());
        samples += f.stats.samples;
    }
    let timed = (cams.len() - 1).max(1);
    Timed {
        wall: median(times),
        cpu: (common::cpu_seconds() - c0) / timed as f64,
        samples: samples / timed as u64,
        first,
    }
}

fn write_png(path: &Path, f: &Frame) {
    let _ = voltile_formats::image::write_png(
        path,
        f.width,
        f.height,
        voltile_formats::image::PixelFormat::Rgba8,
        &f.pixels,
    );
}

/// A volume the bench plans to render: its key, the camera paths, and how to make it.
struct Planned {
    key: String,
    title: String,
    dtype: &'static str,
    tf: TransferFunction,
    from: Viewpoint,
    paths: Vec<Path3>,
    make: Box<dyn Fn() -> AnyVolume>,
}

/// The raw file a volume of the bench was written to, for the peer script: its name and size.
struct Raw {
    name: String,
    bytes: usize,
}

impl Planned {
    /// Makes the volume, writes it as raw bytes (once) and builds the render volume.
    fn load(&self, out: &Path) -> (Raw, RenderVolume) {
        let volume = (self.make)();
        let raw = Raw {
            name: format!("{}.raw", self.key),
            bytes: volume.as_bytes().len(),
        };
        let path = out.join(&raw.name);
        if std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) != raw.bytes as u64 {
            std::fs::write(&path, volume.as_bytes()).expect("write raw");
        }
        (
            raw,
            RenderVolume::new(volume, Placement::default()).expect("volume"),
        )
    }
}

fn run_case(out: &Path, d: &Planned, raw: &Raw, vol: &RenderVolume, path: Path3, frames: usize) {
    let key = format!("{}-{}", d.key, path.key());
    let dims = vol.dims();
    let (lo, hi) = vol.bounds();
    let c = [0, 1, 2].map(|k| (lo[k] + hi[k]) / 2.0);
    let n = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
    let cams: Vec<Camera> = (0..=frames)
        .map(|i| camera(path, d.from, c, n, i))
        .collect();
    if path != Path3::Orbit {
        for cam in &cams {
            assert!(
                fills_frame(vol, cam),
                "{key}: the volume does not fill the frame"
            );
        }
    }
    let scene_json = serde_json::json!({
        "key": key, "title": format!("{}, {}", d.title, path.title()),
        "dims": [dims.x, dims.y, dims.z], "dtype": d.dtype, "raw": raw.name,
        "spacing": [1.0, 1.0, 1.0],
        "width": W, "height": H, "fovy_degrees": FOVY,
        "sample_distance": 1.0,
        "cameras": cams.iter().map(|c| serde_json::json!({
            "eye": c.eye, "target": c.target, "up": c.up,
            "near": if path == Path3::Orbit { 0.01 * 2.2 * n } else { 0.5 },
            "far": 4.0 * 2.2 * n,
        })).collect::<Vec<_>>(),
        "gpu": path == Path3::Orbit,
        "tf": d.tf,
    });
    std::fs::write(
        out.join(format!("case-{key}.json")),
        serde_json::to_string_pretty(&scene_json).expect("json"),
    )
    .expect("write scene");

    let base_rss = rss_kib("VmRSS:");
    let mut full = RenderSettings::new(d.tf.clone());
    full.quality = Quality {
        image_scale: 1.0,
        samples_per_voxel: 1.0,
    };
    let mut shaded = full.clone();
    shaded.shading = Shading::on();
    let t_full = time_frames(vol, &full, &cams);
    let ws_bytes = (rss_kib("VmHWM:").saturating_sub(base_rss)) as f64 * 1024.0;
    let t_shaded = time_frames(vol, &shaded, &cams);
    let mode = |t: &Timed| serde_json::json!({"fps": 1.0 / t.wall, "cpu_ms": t.cpu * 1e3, "samples": t.samples});
    let mut result = serde_json::json!({
        "case": key,
        "title": format!("{}, {}", d.title, path.title()),
        "modes": {"full": mode(&t_full), "shaded": mode(&t_shaded)},
    });
    write_png(&out.join(format!("voltile_full_{key}.png")), &t_full.first);
    write_png(
        &out.join(format!("voltile_shaded_{key}.png")),
        &t_shaded.first,
    );
    if path == Path3::Orbit {
        let mut inter = full.clone();
        inter.quality = INTERACTIVE;
        let t_inter = time_frames(vol, &inter, &cams);
        result["modes"]["interactive"] = mode(&t_inter);
        result["interactive_quality"] = serde_json::json!({
            "image_scale": INTERACTIVE.image_scale, "samples_per_voxel": INTERACTIVE.samples_per_voxel});
        let mut reference = full.clone();
        reference.quality.samples_per_voxel = 8.0;
        let f_ref = render_one(vol, &reference, &cams[0]);
        let mut shaded_ref = shaded.clone();
        shaded_ref.quality.samples_per_voxel = 8.0;
        let f_sref = render_one(vol, &shaded_ref, &cams[0]);
        write_png(&out.join(format!("voltile_reference8_{key}.png")), &f_ref);
        let p = |a: &Frame, b: &Frame| common::psnr(a, b, 1);
        result["psnr"] = serde_json::json!({
            "full": p(&t_full.first, &f_ref),
            "shaded": p(&t_shaded.first, &f_sref),
            "interactive": p(&t_inter.first, &f_ref),
            "fg_full": psnr_foreground(&t_full.first, &f_ref),
            "fg_shaded": psnr_foreground(&t_shaded.first, &f_sref),
            "fg_interactive": psnr_foreground(&t_inter.first, &f_ref),
        });
        let volume_bytes = raw.bytes as f64;
        result["working_set_ratio"] = serde_json::json!(vol.bytes() as f64 / volume_bytes);
        result["peak_working_set_ratio"] = serde_json::json!(ws_bytes / volume_bytes);
    }
    println!("{}", serde_json::to_string(&result).expect("json"));
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let sizes: Vec<u64> = arg("--sizes")
        .unwrap_or_else(|| "256,512".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let frames: usize = arg("--frames")
        .and_then(|s| s.parse().ok())
        .unwrap_or(5)
        .max(1);
    let only: Vec<String> = arg("--only")
        .map(|s| s.split(',').map(str::to_string).collect())
        .unwrap_or_default();
    let wanted = |key: &str| only.is_empty() || only.iter().any(|w| key.contains(w.as_str()));
    let out =
        std::path::PathBuf::from(arg("--out").unwrap_or_else(|| "target/bench-render".into()));
    std::fs::create_dir_all(&out).expect("create output dir");
    let machine = Machine::detect(rayon::current_num_threads());
    eprintln!("{}", machine.describe());

    // The blobs from above one side (the near face and two sides fill the zoomed frame); the
    // head from the front, a little to the side, at eye level (it is only 108 voxels tall);
    // zoomed in from inside, the eye is in the air in front of the face, within the volume's
    // box (inside the head itself the skin band of the function is brain too: an opaque fog).
    let blobs_view = Viewpoint {
        azimuth: 30.0,
        elevation: 20.0,
        outside: 0.72,
        inside: 0.25,
    };
    let head_view = Viewpoint {
        azimuth: 160.0,
        elevation: 5.0,
        outside: 0.62,
        inside: 0.46,
    };
    let mut plan = Vec::new();
    for &n in &sizes {
        let paths = if n == 256 {
            vec![Path3::Orbit, Path3::ZoomOutside, Path3::ZoomInside]
        } else {
            vec![Path3::Orbit]
        };
        plan.push(Planned {
            key: format!("blobs{n}-u8"),
            title: format!("blobs {n}³ u8"),
            dtype: "u8",
            tf: blobs_tf(),
            from: blobs_view,
            paths,
            make: Box::new(move || AnyVolume::U8(common::blobs(n))),
        });
        if n >= 512 {
            plan.push(Planned {
                key: format!("blobs{n}-f32"),
                title: format!("blobs {n}³ f32"),
                dtype: "f32",
                tf: blobs_tf(),
                from: blobs_view,
                paths: vec![Path3::Orbit],
                make: Box::new(move || AnyVolume::F32(common::blobs_field(n))),
            });
        }
    }
    plan.push(Planned {
        key: "ct256x108-i16".into(),
        title: "CT head 256² × 108 i16".into(),
        dtype: "i16",
        tf: common::ct_tf(),
        from: head_view,
        paths: vec![Path3::ZoomOutside, Path3::ZoomInside],
        make: Box::new(|| AnyVolume::I16(common::ct_head(Dims::new(256, 256, 108)))),
    });
    for p in plan {
        let paths: Vec<Path3> = (p.paths.iter().copied())
            .filter(|path| wanted(&format!("{}-{}", p.key, path.key())))
            .collect();
        if paths.is_empty() {
            continue;
        }
        let (raw, vol) = p.load(&out);
        for path in paths {
            run_case(&out, &p, &raw, &vol, path, frames);
        }
    }
    let after = cpu::load_average();
    let mut m = serde_json::to_value(&machine).expect("json");
    m["load_after"] = serde_json::json!(after);
    eprintln!(
        "load average after: {}",
        after.map_or("unknown".into(), |l| format!(
            "{:.2} {:.2} {:.2}",
            l[0], l[1], l[2]
        ))
    );
    std::fs::write(out.join("machine.json"), format!("{m}\n")).expect("write machine.json");
}
