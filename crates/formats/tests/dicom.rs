#![allow(clippy::unwrap_used, clippy::needless_range_loop)]
//! DICOM series written by pydicom during the test: values, order, spacing and orientation as
//! pydicom sees them, and the errors for series Voltile cannot make a volume of.

mod common;

use std::path::{Path, PathBuf};
use voltile_core::{Dims, Frame, VoxelType};
use voltile_formats::{OpenOptions, VolumeReader, dicom};

/// Writes series with pydicom into `dir` (one sub-folder per case) and prints, for each, what
/// pydicom reads: the rescaled voxels (z sorted along the normal, y, x) as little-endian f64.
const WRITE: &str = r#"
import sys, os, json, numpy as np
import pydicom
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import ExplicitVRLittleEndian, ImplicitVRLittleEndian, RLELossless, JPEG2000Lossless, generate_uid, CTImageStorage

out = sys.argv[1]
rows, cols = 6, 5

def write(folder, name, series, position, orientation, pixels, slope=1.0, intercept=-1024.0,
          syntax=ExplicitVRLittleEndian, spacing=(0.7, 0.6), instance=1, signed=False):
    os.makedirs(folder, exist_ok=True)
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = CTImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = syntax
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = CTImageStorage
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = 'CT'
    ds.SeriesInstanceUID = series
    ds.SeriesDescription = 'test head'
    ds.InstanceNumber = instance
    ds.ImagePositionPatient = [float(v) for v in position]
    ds.ImageOrientationPatient = [float(v) for v in orientation]
    ds.PixelSpacing = list(spacing)
    ds.SliceThickness = 5.0
    ds.Rows, ds.Columns = rows, cols
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = 'MONOCHROME2'
    ds.BitsAllocated, ds.BitsStored, ds.HighBit = 16, 12, 11
    ds.PixelRepresentation = 1 if signed else 0
    ds.RescaleSlope, ds.RescaleIntercept = slope, intercept
    arr = pixels.astype(np.int16 if signed else np.uint16)
    if syntax == RLELossless:
        ds.PixelData = arr.tobytes()
        ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds.compress(RLELossless, arr)
    elif syntax == JPEG2000Lossless:
        from pydicom.encaps import encapsulate
        ds.PixelData = encapsulate([b'\xff\x4f\xff\x51' + b'\x00' * 40])
        ds['PixelData'].VR = 'OB'
    else:
        ds.PixelData = arr.tobytes()
    ds.save_as(os.path.join(folder, name), enforce_file_format=True)

def truth(folder):
    files = [os.path.join(folder, f) for f in os.listdir(folder)]
    dss = [pydicom.dcmread(f) for f in files]
    o = np.array(dss[0].ImageOrientationPatient, dtype=float)
    n = np.cross(o[:3], o[3:])
    dss.sort(key=lambda d: float(np.dot(np.array(d.ImagePositionPatient, dtype=float), n)))
    vol = np.stack([d.pixel_array.astype(np.float64) * float(d.RescaleSlope) + float(d.RescaleIntercept) for d in dss])
    return vol

rng = np.random.default_rng(3)
# An oblique CT series of 7 slices, 2.5 mm apart, files named in shuffled order.
series = generate_uid()
row = np.array([np.cos(0.3), np.sin(0.3), 0.0]); col = np.array([-np.sin(0.3) * np.cos(0.2), np.cos(0.3) * np.cos(0.2), -np.sin(0.2)])
normal = np.cross(row, col)
origin = np.array([-100.0, 20.0, 35.0])
order = [4, 0, 6, 2, 5, 1, 3]
for k, z in enumerate(order):
    px = rng.integers(0, 4096, size=(rows, cols))
    write(out + '/oblique', f'IM{k:04d}.dcm', series, origin + 2.5 * z * normal, list(row) + list(col), px, instance=7 - z)
truth(out + '/oblique').astype('<f8').tofile(out + '/oblique.f64')
# The same as RLE lossless, with a slope (f32 output).
series = generate_uid()
for z in range(3):
    px = rng.integers(0, 4096, size=(rows, cols))
    write(out + '/rle', f's{z}.dcm', series, [0, 0, 3.0 * z], [1, 0, 0, 0, 1, 0], px, slope=0.5, intercept=10.0, syntax=RLELossless)
truth(out + '/rle').astype('<f8').tofile(out + '/rle.f64')
# Two series in one folder.
for s in range(2):
    uid = generate_uid()
    for z in range(2):
        write(out + '/mixed', f's{s}_{z}.dcm', uid, [0, 0, z], [1, 0, 0, 0, 1, 0], np.zeros((rows, cols)))
# A missing slice (positions 0, 2, 4, 8), and uneven spacing (0, 2, 4, 5.2).
for name, zs in [('missing', [0, 2, 4, 8]), ('uneven', [0, 2, 4, 5.2])]:
    uid = generate_uid()
    for k, z in enumerate(zs):
        write(out + '/' + name, f'{k}.dcm', uid, [0, 0, z], [1, 0, 0, 0, 1, 0], np.zeros((rows, cols)))
# A transfer syntax this build does not decode (JPEG 2000).
uid = generate_uid()
for z in range(2):
    write(out + '/j2k', f'{z}.dcm', uid, [0, 0, z], [1, 0, 0, 0, 1, 0], np.zeros((rows, cols)), syntax=JPEG2000Lossless)
# Zip archives, as PACS exports hand series out: the oblique series in sub-folders beside a
# text file, the two series, the missing slice; one whose entry would land outside the folder,
# and one whose entry inflates past the size it declares.
import zipfile, struct
def zipdir(folder, name, prefix):
    with zipfile.ZipFile(out + '/' + name, 'w', zipfile.ZIP_DEFLATED) as z:
        z.writestr('README.txt', 'exported by a test')
        for f in sorted(os.listdir(out + '/' + folder)):
            z.write(out + '/' + folder + '/' + f, prefix + f)
zipdir('oblique', 'oblique.zip', 'study/CT 2.5mm/')
zipdir('mixed', 'mixed.zip', '')
zipdir('missing', 'missing.zip', 'series/')
with zipfile.ZipFile(out + '/evil.zip', 'w') as z:
    z.write(out + '/missing/0.dcm', '../evil.dcm')
with zipfile.ZipFile(out + '/bomb.zip', 'w', zipfile.ZIP_DEFLATED) as z:
    z.writestr('bomb.dcm', b'\0' * 100000)
b = bytearray(open(out + '/bomb.zip', 'rb').read())
struct.pack_into('<I', b, 22, 1000)
c = b.rfind(b'PK\x01\x02')
struct.pack_into('<I', b, c + 24, 1000)
open(out + '/bomb.zip', 'wb').write(bytes(b))
print(json.dumps({'row': list(row), 'col': list(col), 'normal': list(normal), 'origin': list(origin)}))
"#;

fn read_all(r: &mut dyn VolumeReader) -> Vec<f64> {
    let h = r.header().clone();
    let mut out = vec![0u8; h.step_bytes() as usize];
    r.read_slices(&mut out).unwrap();
    match h.voxel_type {
        VoxelType::I16 => out
            .chunks_exact(2)
            .map(|b| i16::from_ne_bytes([b[0], b[1]]) as f64)
            .collect(),
        VoxelType::F32 => out
            .chunks_exact(4)
            .map(|b| f32::from_ne_bytes([b[0], b[1], b[2], b[3]]) as f64)
            .collect(),
        t => panic!("unexpected type {t}"),
    }
}

fn truth(path: &Path) -> Vec<f64> {
    std::fs::read(path)
        .unwrap()
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn err(inputs: &[PathBuf], opts: &OpenOptions) -> String {
    match dicom::open(inputs, opts) {
        Ok(_) => panic!("{inputs:?} opened"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn pydicom_series_read_as_pydicom_reads_them() {
    let Some(py) = common::python_with("pydicom, numpy", "dicom_series") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = common::run_python(&py, WRITE, &[dir.path()]);
    let geo: serde_json::Value = serde_json::from_slice(&out).unwrap();
    let vec3 = |k: &str| -> [f64; 3] {
        let v: Vec<f64> = serde_json::from_value(geo[k].clone()).unwrap();
        [v[0], v[1], v[2]]
    };
    let o = OpenOptions::default();

    // The oblique CT series: sorted along the normal whatever the file names, in HU as i16,
    // spacing from the positions (2.5 mm, not SliceThickness 5), LPS orientation.
    let folder = dir.path().join("oblique");
    assert!(dicom::is_dicom_dir(&folder));
    let mut r = dicom::open(std::slice::from_ref(&folder), &o).unwrap();
    let h = r.header().clone();
    assert_eq!(h.dims, Dims::new(5, 6, 7));
    assert_eq!(h.voxel_type, VoxelType::I16);
    assert!((h.spacing.x - 0.6).abs() < 1e-9 && (h.spacing.y - 0.7).abs() < 1e-9);
    assert!((h.spacing.z - 2.5).abs() < 1e-6, "{:?}", h.spacing);
    assert_eq!(h.space.frame, Frame::Lps);
    for (a, want) in [vec3("row"), vec3("col"), vec3("normal")]
        .iter()
        .enumerate()
    {
        for c in 0..3 {
            assert!(
                (h.space.directions[a][c] - want[c]).abs() < 1e-6,
                "{:?}",
                h.space
            );
        }
    }
    for c in 0..3 {
        assert!((h.space.origin[c] - vec3("origin")[c]).abs() < 1e-6);
    }
    assert_eq!(read_all(r.as_mut()), truth(&dir.path().join("oblique.f64")));
    // The same through open_reader (a folder of DICOM files).
    let r = voltile_formats::open_reader(&folder, &o).unwrap();
    assert_eq!(r.header().dims, Dims::new(5, 6, 7));

    // The same series zipped in sub-folders beside a text file: the same voxels and geometry;
    // the source names the archive, and the extracted copy is gone with the reader.
    let zips = || {
        std::fs::read_dir(std::env::temp_dir())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with("voltile-dicom-zip-")
            })
            .count()
    };
    let before = zips();
    let archive = dir.path().join("oblique.zip");
    let mut z = voltile_formats::open_reader(&archive, &o).unwrap();
    assert_eq!(zips(), before + 1, "extracted once");
    assert_eq!(z.header().dims, h.dims);
    assert_eq!(z.header().space, h.space);
    assert!(
        z.header().source.contains("oblique.zip")
            && !z.header().source.contains("voltile-dicom-zip-"),
        "{}",
        z.header().source
    );
    assert_eq!(read_all(z.as_mut()), truth(&dir.path().join("oblique.f64")));
    drop(z);
    assert_eq!(
        zips(),
        before,
        "the extracted copy is removed with the reader"
    );
    // Two series in an archive are listed like those of a folder; a missing slice names the
    // file inside the archive; an entry leaving the folder, and one inflating past its size,
    // are refused.
    assert_eq!(
        dicom::list_series(&[dir.path().join("mixed.zip")])
            .unwrap()
            .len(),
        2
    );
    let e = err(&[dir.path().join("missing.zip")], &o);
    assert!(
        e.contains("slice is missing")
            && e.contains("missing.zip/series/2.dcm")
            && !e.contains("voltile-dicom-zip-"),
        "{e}"
    );
    let e = err(&[dir.path().join("evil.zip")], &o);
    assert!(e.contains("evil.zip") && e.contains("outside"), "{e}");
    let e = err(&[dir.path().join("bomb.zip")], &o);
    assert!(e.contains("bomb.zip") && e.contains("bomb.dcm"), "{e}");
    assert_eq!(zips(), before, "nothing is left of refused archives");
    let fake = dir.path().join("fake.zip");
    std::fs::write(&fake, b"not an archive").unwrap();
    let e = voltile_formats::open_reader(&fake, &o)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("fake.zip") && e.contains("not a zip archive"),
        "{e}"
    );

    // RLE lossless with slope 0.5: f32 values.
    let mut r = dicom::open(&[dir.path().join("rle")], &o).unwrap();
    assert_eq!(r.header().voxel_type, VoxelType::F32);
    assert_eq!(read_all(r.as_mut()), truth(&dir.path().join("rle.f64")));

    // Two series: listed, refused without --series, each readable with it.
    let mixed = vec![dir.path().join("mixed")];
    let list = dicom::list_series(&mixed).unwrap();
    assert_eq!(list.len(), 2);
    let e = err(&mixed, &o);
    assert!(e.contains("2 series") && e.contains(&list[1].uid), "{e}");
    for s in &list {
        let pick = OpenOptions {
            series: Some(s.uid.clone()),
            ..Default::default()
        };
        let r = dicom::open(&mixed, &pick).unwrap();
        assert_eq!(r.header().dims.z, 2);
    }
    let e = err(
        &mixed,
        &OpenOptions {
            series: Some("1.2.3".into()),
            ..Default::default()
        },
    );
    assert!(e.contains("no series \"1.2.3\""), "{e}");

    // A missing slice, uneven spacing, an undecodable syntax: each names a file.
    let e = err(&[dir.path().join("missing")], &o);
    assert!(e.contains("slice is missing") && e.contains("2.dcm"), "{e}");
    let e = err(&[dir.path().join("uneven")], &o);
    assert!(
        e.contains("uneven slice spacing") && e.contains("3.dcm"),
        "{e}"
    );
    let e = err(&[dir.path().join("j2k")], &o);
    assert!(
        e.contains("1.2.840.10008.1.2.4.90") && e.contains("cannot be decoded"),
        "{e}"
    );
}

/// Found by the `dicom` fuzz target: a 783-byte file whose element declares 408 MB. The
/// parser sets aside (and zero-fills) a declared length before reading it, so opening the file
/// cost 408 MB; the reader now refuses it first, naming the first element longer than the rest
/// of the file and the bytes left.
/// The second: an element with an unknown VR, which the parser reads as UN with a 32-bit
/// length (1.5 GB here), where the first version of the check read a 16-bit one.
#[test]
fn an_element_longer_than_its_file_is_refused_before_it_is_read() {
    for name in ["dicom-408mb-element.dcm", "dicom-unknown-vr-1.5gb.dcm"] {
        let dir = tempfile::tempdir().unwrap();
        let series = dir.path().join("series");
        std::fs::create_dir_all(&series).unwrap();
        std::fs::copy(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("tests/data")
                .join(name),
            series.join("s0.dcm"),
        )
        .unwrap();
        let e = err(&[series], &OpenOptions::default());
        assert!(
            e.contains("s0.dcm") && e.contains(" declares ") && e.contains("left in the file"),
            "{name}: {e}"
        );
    }
}

/// Found by the `dicom` fuzz target (campaign of issue 15): a 753-byte file whose Columns
/// (0028,0011) is a US value of 39 bytes. The parser read 19 values (38 bytes) and went on one
/// byte behind the length check's walk, so it read the next header from the middle of one and
/// set aside 671 MB for an "OB" value that the check had never seen. The reader now refuses a
/// binary-number value that is not a whole number of values, naming the element.
#[test]
fn a_binary_value_of_a_partial_number_of_values_is_refused_before_it_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let series = dir.path().join("series");
    std::fs::create_dir_all(&series).unwrap();
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dicom-odd-length-us-671mb.dcm"),
        series.join("s0.dcm"),
    )
    .unwrap();
    let e = err(&[series], &OpenOptions::default());
    assert!(
        e.contains("s0.dcm")
            && e.contains("(0028,0011)")
            && e.contains("declares 39 bytes, not a whole number of its 2-byte US values"),
        "{e}"
    );
}

/// Found by the `dicom` fuzz target (campaign of issue 15): a 347-byte file whose meta group
/// length (0002,0000) says 188 bytes where its group-2 elements take 124. The parser reads meta
/// elements until the group length, so it read four more, started the (implicit VR) data set 68
/// bytes later than the length check's walk, and set aside 788 MB for a (0000,0000) value the
/// check had never seen. The check now ends the meta group where the parser does, and refuses
/// the element there.
#[test]
fn the_data_set_is_checked_from_where_the_meta_group_length_ends_it() {
    let dir = tempfile::tempdir().unwrap();
    let series = dir.path().join("series");
    std::fs::create_dir_all(&series).unwrap();
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dicom-meta-group-length-788mb.dcm"),
        series.join("s0.dcm"),
    )
    .unwrap();
    let e = err(&[series], &OpenOptions::default());
    assert!(
        e.contains("s0.dcm")
            && e.contains("element (0000,0000) at byte 344 declares 788529152 bytes")
            && e.contains("left in the file"),
        "{e}"
    );
}
