//! Writing 2D images (rendered frames, slices, histograms) as PNG, atomically.

use crate::FormatError;
use std::io::Write;
use std::path::Path;

/// Pixel layout of an image buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    Gray8,
    Rgb8,
    Rgba8,
}

impl PixelFormat {
    pub fn channels(self) -> usize {
        match self {
            PixelFormat::Gray8 => 1,
            PixelFormat::Rgb8 => 3,
            PixelFormat::Rgba8 => 4,
        }
    }
}

/// Encodes an 8-bit image as PNG (fast compression). `pixels` is row-major, top row first.
pub fn encode_png(
    width: u32,
    height: u32,
    format: PixelFormat,
    pixels: &[u8],
) -> Result<Vec<u8>, FormatError> {
    let expected = width as usize * height as usize * format.channels();
    if pixels.len() != expected || width == 0 || height == 0 {
        return Err(FormatError::Usage(format!(
            "image {width}×{height} {format:?} needs {expected} bytes, got {}",
            pixels.len()
        )));
    }
    let mut out = Vec::with_capacity(expected / 2 + 1024);
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(match format {
            PixelFormat::Gray8 => png::ColorType::Grayscale,
            PixelFormat::Rgb8 => png::ColorType::Rgb,
            PixelFormat::Rgba8 => png::ColorType::Rgba,
        });
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc
            .write_header()
            .map_err(|e| FormatError::Usage(format!("PNG encoder: {e}")))?;
        w.write_image_data(pixels)
            .map_err(|e| FormatError::Usage(format!("PNG encoder: {e}")))?;
    }
    Ok(out)
}

/// Writes a PNG file atomically (temporary file in the same folder, then rename).
pub fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    format: PixelFormat,
    pixels: &[u8],
) -> Result<(), FormatError> {
    let bytes = encode_png(width, height, format, pixels)?;
    write_file_atomic(path, &bytes)
}

/// Writes bytes to `path` through a temporary sibling file and a rename, so readers never see a
/// half-written file.
pub fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(FormatError::io(path, e));
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip() {
        let px: Vec<u8> = (0..4 * 3 * 2).map(|i| i as u8 * 7).collect();
        let bytes = encode_png(4, 2, PixelFormat::Rgb8, &px).unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (4, 2));
        assert_eq!(&buf[..info.buffer_size()], &px[..]);
        assert!(encode_png(4, 2, PixelFormat::Rgb8, &px[1..]).is_err());
    }
}
