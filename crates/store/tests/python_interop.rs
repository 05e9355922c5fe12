//! Interoperability with zarr-python 3: it opens what Voltile writes (values of levels 0 and 1,
//! OME-NGFF 0.5 metadata), and Voltile's `open_foreign` reads what it writes (a Zarr v3 array and an
//! OME-Zarr 0.4 image in Zarr v2 format with Blosc).
//!
//! The interpreter is `$VOLTILE_PYTHON`, else the workspace venv (`.venv/bin/python`, made by
//! `scripts/python-venv.sh`). Without one the tests print a notice and pass, unless
//! `VOLTILE_REQUIRE_PYTHON=1`, when they fail.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use voltile_core::{Dims, Spacing, Voxel, VoxelType};
use voltile_formats::{FormatError, VolumeHeader, VolumeReader};
use voltile_store::{ImportOptions, NoProgress, Store, open_foreign};

fn python() -> Option<PathBuf> {
    let p = std::env::var_os("VOLTILE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"));
    let ok = p.exists()
        && Command::new(&p)
            .args(["-c", "import zarr, numcodecs, numpy"])
            .status()
            .is_ok_and(|s| s.success());
    if ok {
        return Some(p);
    }
    if std::env::var("VOLTILE_REQUIRE_PYTHON").as_deref() == Ok("1") {
        panic!(
            "VOLTILE_REQUIRE_PYTHON=1 but {} cannot import zarr, numcodecs, numpy",
            p.display()
        );
    }
    eprintln!(
        "skipping: no python with zarr at {} (run scripts/python-venv.sh)",
        p.display()
    );
    None
}

fn run_py(py: &Path, script: &str, args: &[&Path]) {
    let out = Command::new(py)
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python failed:\nstdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

struct Bytes {
    header: VolumeHeader,
    data: Vec<u8>,
    off: usize,
}
impl VolumeReader for Bytes {
    fn header(&self) -> &VolumeHeader {
        &self.header
    }
    fn read_slices(&mut self, out: &mut [u8]) -> Result<(), FormatError> {
        out.copy_from_slice(&self.data[self.off..self.off + out.len()]);
        self.off += out.len();
        Ok(())
    }
}

const CHECK_VOLTILE: &str = r#"
import sys, os, json, numpy as np, zarr
root, expected = sys.argv[1], json.load(open(sys.argv[2]))
# An s3:// root is read through s3fs, with the options (credentials, endpoint) given here.
opts = json.loads(os.environ.get("VOLTILE_STORAGE_OPTIONS", "null"))
for case in expected:
    url = root + "/" + case["name"] + ".ome.zarr"
    g = zarr.open_group(url, mode="r", storage_options=opts) if opts else zarr.open_group(url, mode="r")
    ome = g.attrs["ome"]
    assert ome["version"] == "0.5", ome
    ms = ome["multiscales"][0]
    axes = [a["name"] for a in ms["axes"]]
    assert axes == case["axes"], axes
    assert [d["path"] for d in ms["datasets"]] == [str(i) for i in range(len(case["scales"]))]
    for d, s in zip(ms["datasets"], case["scales"]):
        got = d["coordinateTransformations"][0]["scale"]
        assert np.allclose(got, s), (got, s)
    for level in (0, 1):
        a = g[str(level)]
        want = np.fromfile(case["files"][level], dtype=case["dtype"]).reshape(case["shapes"][level])
        assert a.shape == want.shape, (a.shape, want.shape)
        assert a.dtype == want.dtype, (a.dtype, want.dtype)
        got = a[...]
        assert np.array_equal(got, want), (case["name"], level)
    assert g.attrs["voltile"]["dims"]["x"] == case["shapes"][0][-1]
print("ok")
"#;

fn write_bin<T: Voxel>(p: &Path, v: &[T]) {
    std::fs::write(p, bytemuck::cast_slice::<T, u8>(v)).unwrap();
}

#[test]
fn zarr_python_reads_what_voltile_writes() {
    let Some(py) = python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let store = Store::open(&tmp.path().join("store")).unwrap();
    let exp = import_cases(&[&store], tmp.path());
    run_py(&py, CHECK_VOLTILE, &[store.root(), &exp]);
}

mod s3_server;

/// zarr-python, through s3fs, opens the datasets Voltile imported into S3-compatible object
/// storage (a real s3s-fs on loopback): the same metadata and values as the same imports in a
/// directory, read by Voltile there.
#[test]
fn zarr_python_reads_what_voltile_puts_in_s3() {
    let Some(py) = python() else { return };
    let has_s3fs = Command::new(&py)
        .args(["-c", "import s3fs"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_s3fs {
        assert!(
            std::env::var("VOLTILE_REQUIRE_PYTHON").as_deref() != Ok("1"),
            "VOLTILE_REQUIRE_PYTHON=1 but {} cannot import s3fs",
            py.display()
        );
        eprintln!(
            "skipping: no s3fs in {} (run scripts/python-venv.sh)",
            py.display()
        );
        return;
    }
    let Some(server) = s3_server::Server::start() else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let local = Store::open(&tmp.path().join("store")).unwrap();
    let url = format!("s3://{}/lab", s3_server::BUCKET);
    let s3 = Store::open_s3(&url, &server.settings(s3_server::SECRET)).unwrap();
    let exp = import_cases(&[&local, &s3], tmp.path());
    let options = serde_json::json!({
        "key": s3_server::ACCESS,
        "secret": s3_server::SECRET,
        "client_kwargs": {"endpoint_url": server.endpoint, "region_name": "us-east-1"},
    });
    let out = Command::new(&py)
        .arg("-c")
        .arg(CHECK_VOLTILE)
        .arg(&url)
        .arg(&exp)
        .env("VOLTILE_STORAGE_OPTIONS", options.to_string())
        .output()
        .unwrap();
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).contains("ok"),
        "zarr-python over s3fs failed:\nstdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Imports the test volumes (u16; f32 with two time steps; sharded i8) into every store of
/// `stores`, writes levels 0 and 1 as read from the first one into files under `tmp`, and
/// returns the JSON file that tells `CHECK_VOLTILE` what to expect.
fn import_cases(stores: &[&Store], tmp: &Path) -> PathBuf {
    let store = stores[0];
    let mut cases = Vec::new();
    for (name, ty, steps, shard) in [
        ("u16", VoxelType::U16, 1u64, None),
        ("f32t", VoxelType::F32, 2, None),
        ("sh", VoxelType::I8, 1, Some(2)),
    ] {
        let d = Dims::new(70, 33, 19);
        let n = d.voxels() as usize * steps as usize;
        let data: Vec<u8> = voltile_core::with_voxel_type!(ty, T => {
            let v: Vec<T> = (0..n).map(|i| T::from_f64(((i * 37) % 251) as f64 - 60.0 + (i % 7) as f64 * 0.25)).collect();
            bytemuck::cast_slice::<T, u8>(&v).to_vec()
        });
        let header = VolumeHeader {
            dims: d,
            voxel_type: ty,
            spacing: Spacing {
                x: 0.5,
                y: 0.75,
                z: 2.0,
            },
            time_steps: steps,
            time_step_seconds: Some(3.0),
            source: "python interop".into(),
            space: Default::default(),
        };
        let opts = ImportOptions {
            chunk: 16,
            shard_chunks: shard,
            ..Default::default()
        };
        let mut info = None;
        for st in stores {
            let mut reader = Bytes {
                header: header.clone(),
                data: data.clone(),
                off: 0,
            };
            let i = st.import(name, &mut reader, &opts, &NoProgress).unwrap();
            info.get_or_insert(i);
        }
        let info = info.unwrap();
        let ds = store.dataset(name).unwrap();
        let mut files = Vec::new();
        let mut shapes = Vec::new();
        for level in 0..2 {
            let ld = info.levels[level].dims;
            let f = tmp.join(format!("{name}-{level}.bin"));
            voltile_core::with_voxel_type!(ty, T => {
                let mut all: Vec<T> = Vec::new();
                for t in 0..steps {
                    let mut v = vec![T::default(); ld.voxels() as usize];
                    ds.read_region_into(level, t, &ld.full_region(), &mut v).unwrap();
                    all.extend(v);
                }
                write_bin(&f, &all);
            });
            files.push(f.display().to_string());
            let mut s = vec![ld.z, ld.y, ld.x];
            if steps > 1 {
                s.insert(0, steps);
            }
            shapes.push(s);
        }
        let mut axes = vec!["z", "y", "x"];
        let scales: Vec<Vec<f64>> = info
            .levels
            .iter()
            .map(|l| {
                let mut s = vec![l.spacing.z, l.spacing.y, l.spacing.x];
                if steps > 1 {
                    s.insert(0, 3.0);
                }
                s
            })
            .collect();
        if steps > 1 {
            axes.insert(0, "t");
        }
        let dtype = match ty {
            VoxelType::U16 => "<u2",
            VoxelType::F32 => "<f4",
            _ => "i1",
        };
        cases.push(serde_json::json!({"name": name, "axes": axes, "scales": scales, "files": files, "shapes": shapes, "dtype": dtype}));
    }
    let exp = tmp.join("expected.json");
    std::fs::write(&exp, serde_json::to_vec(&cases).unwrap()).unwrap();
    exp
}

const WRITE_FOREIGN: &str = r#"
import sys, numpy as np, zarr, numcodecs
out = sys.argv[1]
z, y, x = 21, 34, 45
v = (np.arange(z * y * x, dtype=np.int64).reshape(z, y, x) * 7919 % 65521).astype("<u2")
v.tofile(out + "/v3.bin")
a = zarr.create_array(out + "/v3.zarr", shape=v.shape, chunks=(8, 16, 16), dtype="uint16", zarr_format=3)
a[...] = v
# OME-Zarr 0.4 in Zarr v2 with Blosc, 5D t,c,z,y,x, big-endian float32 at level 0.
w = (np.sin(np.arange(2 * z * y * x).reshape(2, 1, z, y, x) * 0.01) * 100).astype(">f4")
w.astype("<f4").tofile(out + "/v2.bin")
g = zarr.open_group(out + "/ome04.zarr", mode="w", zarr_format=2)
a0 = g.create_array("0", shape=w.shape, chunks=(1, 1, 8, 16, 16), dtype=">f4",
                    compressors=numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE))
a0[...] = w
a1 = g.create_array("1", shape=(2, 1, 11, 17, 23), chunks=(1, 1, 8, 16, 16), dtype=">f4",
                    compressors=numcodecs.Blosc(cname="zstd", clevel=3))
g.attrs["multiscales"] = [{
    "version": "0.4", "name": "foreign",
    "axes": [{"name": "t", "type": "time", "unit": "millisecond"}, {"name": "c", "type": "channel"},
             {"name": "z", "type": "space"}, {"name": "y", "type": "space"}, {"name": "x", "type": "space"}],
    "datasets": [
        {"path": "0", "coordinateTransformations": [{"type": "scale", "scale": [40.0, 1.0, 2.5, 0.5, 0.25]}]},
        {"path": "1", "coordinateTransformations": [{"type": "scale", "scale": [1.0, 1.0, 5.0, 1.0, 0.5]}]}],
}]
print("ok")
"#;

#[test]
fn voltile_reads_what_zarr_python_writes() {
    let Some(py) = python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    run_py(&py, WRITE_FOREIGN, &[tmp.path()]);

    let mut r = open_foreign(&tmp.path().join("v3.zarr")).unwrap();
    let h = r.header().clone();
    assert_eq!(
        (h.dims, h.voxel_type, h.time_steps),
        (Dims::new(45, 34, 21), VoxelType::U16, 1)
    );
    let mut got = vec![0u8; h.step_bytes() as usize];
    // Read in uneven slabs to cross chunk boundaries.
    let sb = h.slice_bytes();
    r.read_slices(&mut got[..5 * sb]).unwrap();
    r.read_slices(&mut got[5 * sb..]).unwrap();
    let want: Vec<u16> =
        bytemuck::pod_collect_to_vec(&std::fs::read(tmp.path().join("v3.bin")).unwrap());
    assert_eq!(bytemuck::pod_collect_to_vec::<u8, u16>(&got), want);
    assert!(r.read_slices(&mut vec![0u8; sb]).is_err());

    let mut r = open_foreign(&tmp.path().join("ome04.zarr")).unwrap();
    let h = r.header().clone();
    assert_eq!(
        (h.dims, h.voxel_type, h.time_steps),
        (Dims::new(45, 34, 21), VoxelType::F32, 2)
    );
    assert_eq!(
        h.spacing,
        Spacing {
            x: 0.25,
            y: 0.5,
            z: 2.5
        }
    );
    // The time axis: 40 milliseconds between steps.
    let dt = h.time_step_seconds.expect("time step read from the t axis");
    assert!((dt - 0.04).abs() < 1e-12, "{dt}");
    let mut got = vec![0u8; h.step_bytes() as usize * 2];
    r.read_slices(&mut got).unwrap();
    let want: Vec<f32> =
        bytemuck::pod_collect_to_vec(&std::fs::read(tmp.path().join("v2.bin")).unwrap());
    assert_eq!(bytemuck::pod_collect_to_vec::<u8, f32>(&got), want);

    // And a foreign image imports like any file.
    let store = Store::open(&tmp.path().join("store")).unwrap();
    let mut r = open_foreign(&tmp.path().join("ome04.zarr")).unwrap();
    let info = store
        .import(
            "foreign",
            r.as_mut(),
            &ImportOptions::default(),
            &NoProgress,
        )
        .unwrap();
    assert_eq!(info.time_steps, 2);
    assert_eq!(info.time_step_seconds, Some(dt));
    let ds = store.dataset("foreign").unwrap();
    let mut v = vec![0f32; (45 * 34 * 21) as usize];
    ds.read_region_into(0, 1, &info.dims.full_region(), &mut v)
        .unwrap();
    assert_eq!(v, want[want.len() / 2..]);
    // Not zarr at all: a clear error.
    let e = open_foreign(tmp.path()).err().unwrap();
    assert!(e.to_string().contains("not a Zarr"), "{e}");
}
