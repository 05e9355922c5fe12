//! The store in S3-compatible object storage, against a real S3 server (`s3_server`: s3s-fs on
//! loopback, whose files are the independent truth of what was uploaded).

#![allow(clippy::unwrap_used)]

use std::path::Path;
use voltile_core::{AnyVolume, Dims, Region, Spacing, Volume};
use voltile_formats::MemoryReader;
use voltile_store::{ImportOptions, NoProgress, Store, StoreError};

mod s3_server;
use s3_server::{BUCKET, SECRET, Server};

/// The store at `prefix` of the test bucket, as a user reaches it.
fn store(server: &Server, prefix: &str) -> Store {
    Store::open_s3(&format!("s3://{BUCKET}/{prefix}"), &server.settings(SECRET)).unwrap()
}

/// Every file under `dir`, relative, sorted.
fn files(dir: &Path) -> Vec<String> {
    fn walk(base: &Path, dir: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.push(p.strip_prefix(base).unwrap().display().to_string());
            }
        }
    }
    let mut out = Vec::new();
    if dir.is_dir() {
        walk(dir, dir, &mut out);
    }
    out.sort();
    out
}

/// A u16 field with structure at every level (the pyramid has three levels at 16³ chunks).
fn field(d: Dims, seed: u64) -> Volume<u16> {
    let mut v = Vec::with_capacity(d.voxels() as usize);
    for z in 0..d.z {
        for y in 0..d.y {
            for x in 0..d.x {
                v.push(((x * 7 + y * 13 + z * 29 + seed * 1000) % 4001) as u16);
            }
        }
    }
    Volume::from_vec(d, v).unwrap()
}

fn import(store: &Store, name: &str, vol: &Volume<u16>, overwrite: bool) -> Result<(), StoreError> {
    let opts = ImportOptions {
        chunk: 16,
        overwrite,
        ..Default::default()
    };
    let mut r = MemoryReader::new(AnyVolume::from(vol.clone()), Spacing::default(), "test");
    store.import(name, &mut r, &opts, &NoProgress).map(|_| ())
}

fn read_all(store: &Store, name: &str, level: usize) -> AnyVolume {
    let ds = store.dataset(name).unwrap();
    let d = ds.info().levels[level].dims;
    ds.read_region(level, 0, &d.full_region()).unwrap()
}

#[test]
fn import_list_read_overwrite_and_remove_in_s3() {
    let Some(server) = Server::start() else {
        return;
    };
    let s3 = store(&server, "projects/ct");
    let local_dir = tempfile::tempdir().unwrap();
    let local = Store::open(local_dir.path()).unwrap();
    let d = Dims::new(70, 50, 40);
    let vol = field(d, 1);

    assert!(s3.list().unwrap().is_empty());
    import(&s3, "head", &vol, false).unwrap();
    import(&local, "head", &vol, false).unwrap();

    // The server holds exactly the files of the same import in a directory store.
    let uploaded = files(&server.object("projects/ct/head.ome.zarr"));
    assert_eq!(uploaded, files(&local.dataset_path("head").unwrap()));
    assert!(uploaded.contains(&"zarr.json".to_string()));
    assert!(
        uploaded.iter().any(|f| f.starts_with("0/c/")),
        "{uploaded:?}"
    );
    // Nothing is staged beside it, and the local copy is gone.
    assert_eq!(
        files(&server.object("projects/ct")).len(),
        uploaded.len(),
        "only the dataset's own objects"
    );

    // Listed and read back from a fresh client (no cache): the same metadata and voxels.
    let again = store(&server, "projects/ct/");
    let names: Vec<String> = again.list().unwrap().into_iter().map(|i| i.name).collect();
    assert_eq!(names, ["head"]);
    let info = again.info("head").unwrap();
    assert_eq!(info.levels.len(), local.info("head").unwrap().levels.len());
    assert_eq!(info.levels[0].dims, d);
    assert_eq!(read_all(&again, "head", 0), AnyVolume::from(vol.clone()));
    for level in 1..info.levels.len() {
        assert_eq!(
            read_all(&again, "head", level),
            read_all(&local, "head", level),
            "level {level}"
        );
    }
    let region = Region::new([3, 5, 7], [61, 44, 33]);
    assert_eq!(
        again
            .dataset("head")
            .unwrap()
            .read_region(0, 0, &region)
            .unwrap(),
        AnyVolume::from(vol.crop(&region).unwrap())
    );
    // A dataset handle outlives its store (and the store's client threads stay for it).
    let held = store(&server, "projects/ct").dataset("head").unwrap();
    assert_eq!(
        held.read_region(0, 0, &d.full_region()).unwrap(),
        AnyVolume::from(vol.clone())
    );
    // Another prefix of the same bucket is another store.
    assert!(store(&server, "projects/mr").list().unwrap().is_empty());

    // Overwrite: refused unless asked; then the new voxels, also through the open store.
    let vol2 = field(d, 2);
    assert!(matches!(
        import(&s3, "head", &vol2, false),
        Err(StoreError::Exists { .. })
    ));
    assert_eq!(read_all(&s3, "head", 0), AnyVolume::from(vol.clone()));
    import(&s3, "head", &vol2, true).unwrap();
    assert_eq!(read_all(&s3, "head", 0), AnyVolume::from(vol2));

    // Remove: gone from the list, and no object of it is left on the server.
    s3.remove("head").unwrap();
    assert!(s3.list().unwrap().is_empty());
    assert!(files(&server.object("projects/ct")).is_empty());
    match s3.remove("head") {
        Err(StoreError::NotFound {
            remote: Some(url), ..
        }) => {
            assert_eq!(url, format!("s3://{BUCKET}/projects/ct/"))
        }
        other => panic!("expected NotFound naming the store, got {other:?}"),
    }
    assert!(matches!(
        s3.dataset("head"),
        Err(StoreError::NotFound { .. })
    ));
}

#[test]
fn a_cut_short_upload_is_invisible_and_its_leftovers_are_not_read_as_data() {
    let Some(server) = Server::start() else {
        return;
    };
    let s3 = store(&server, "");
    let d = Dims::new(48, 48, 48);
    let vol = field(d, 3);
    import(&s3, "wave", &vol, false).unwrap();

    // An upload cut short: every object but the root zarr.json, which goes last.
    std::fs::remove_file(server.object("wave.ome.zarr/zarr.json")).unwrap();
    let fresh = store(&server, "");
    assert!(fresh.list().unwrap().is_empty());
    assert!(matches!(
        fresh.info("wave"),
        Err(StoreError::NotFound { .. })
    ));

    // A new import of the name, all zeros: the importer stores no all-zero chunk, so a stale
    // chunk of the old upload left in place would be read as data. The zeros come back.
    let zeros = Volume::from_vec(d, vec![0u16; d.voxels() as usize]).unwrap();
    import(&fresh, "wave", &zeros, false).unwrap();
    assert_eq!(read_all(&fresh, "wave", 0), AnyVolume::from(zeros));
    assert!(
        !files(&server.object("wave.ome.zarr"))
            .iter()
            .any(|f| f.starts_with("0/c/")),
        "no chunk of level 0 is stored for zeros"
    );
}

#[test]
fn faults_are_errors_that_name_the_store() {
    let Some(server) = Server::start() else {
        return;
    };
    let s3 = store(&server, "p");
    let vol = field(Dims::new(40, 40, 40), 4);
    import(&s3, "v", &vol, false).unwrap();

    // Refused credentials.
    let bad = Store::open_s3(&format!("s3://{BUCKET}/p"), &server.settings("wrong")).unwrap();
    let e = bad.list().unwrap_err().to_string();
    assert!(e.contains("credentials were refused"), "{e}");
    assert!(e.contains(&format!("s3://{BUCKET}/p/")), "{e}");
    let e = import(&bad, "w", &vol, false).unwrap_err().to_string();
    assert!(e.contains("credentials were refused"), "{e}");

    // A bucket that is not there.
    let none = Store::open_s3("s3://no-such-bucket/p", &server.settings(SECRET)).unwrap();
    // An import says so before it writes anything.
    let e = import(&none, "w", &vol, false).unwrap_err().to_string();
    assert!(e.contains("the bucket does not exist"), "{e}");
    let e = none.list().unwrap_err().to_string();
    assert!(
        e.contains("s3://no-such-bucket/p/") && e.contains("the bucket does not exist"),
        "{e}"
    );

    // A truncated chunk: the read fails with a message, it does not panic or return garbage.
    let chunk = files(&server.object("p/v.ome.zarr"))
        .into_iter()
        .find(|f| f.starts_with("0/c/"))
        .unwrap();
    let f = server.object(&format!("p/v.ome.zarr/{chunk}"));
    let len = std::fs::metadata(&f).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&f)
        .unwrap()
        .set_len(len / 2)
        .unwrap();
    let fresh = store(&server, "p");
    let ds = fresh.dataset("v").unwrap();
    let err = ds
        .read_region(0, 0, &Dims::new(40, 40, 40).full_region())
        .unwrap_err()
        .to_string();
    assert!(err.contains("v.ome.zarr"), "{err}");

    // An unreachable store: an error naming it, after bounded retries.
    let mut gone = server.settings(SECRET);
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    gone[0].1 = format!("http://127.0.0.1:{port}");
    let e = Store::open_s3(&format!("s3://{BUCKET}/p"), &gone)
        .unwrap()
        .list()
        .unwrap_err()
        .to_string();
    assert!(e.contains("could not be reached"), "{e}");
    assert!(e.contains(&format!("s3://{BUCKET}/p/")), "{e}");

    // Bad URLs and settings are refused before any request.
    for (url, why) in [
        ("s3://", "no bucket"),
        ("s3://b/../x", "'..'"),
        ("s3://b/p?x=1", "query"),
    ] {
        let e = Store::open_s3(url, &[]).unwrap_err().to_string();
        assert!(e.contains(why), "{url}: {e}");
    }
    let e = Store::open_s3("s3://b/p", &[("AWS_NOT_A_SETTING".into(), "1".into())])
        .unwrap_err()
        .to_string();
    assert!(e.contains("AWS_NOT_A_SETTING is not an S3 setting"), "{e}");
}

#[test]
fn a_shard_larger_than_one_request_is_uploaded_in_parts() {
    let Some(server) = Server::start() else {
        return;
    };
    let s3 = store(&server, "big");
    // 256³ of noise, one shard of 4³ chunks: about 16 MiB that zstd cannot shrink, above
    // the single-request limit, so it goes up as a multipart upload of two parts.
    let d = Dims::new(256, 256, 256);
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let noise: Vec<u8> = (0..d.voxels())
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 32) as u8
        })
        .collect();
    let vol = Volume::from_vec(d, noise).unwrap();
    let opts = ImportOptions {
        chunk: 64,
        shard_chunks: Some(4),
        ..Default::default()
    };
    let mut r = MemoryReader::new(AnyVolume::from(vol.clone()), Spacing::default(), "noise");
    s3.import("noise", &mut r, &opts, &NoProgress).unwrap();
    let shard = server.object("big/noise.ome.zarr/0/c/0/0/0");
    let size = std::fs::metadata(&shard).unwrap().len();
    assert!(size > 16 << 20, "the shard is {size} bytes");
    let fresh = store(&server, "big");
    assert_eq!(read_all(&fresh, "noise", 0), AnyVolume::from(vol));
}
