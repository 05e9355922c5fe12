//! Binary messages: rendered frames and regions of voxels.
//!
//! Both share one layout, easy to read from JavaScript (`DataView` + `TextDecoder`):
//!
//! ```text
//! magic (4 bytes) | header length n (u32, little endian) | header (n bytes of UTF-8 JSON) | payload
//! ```
//!
//! A frame's payload is a JPEG or PNG image ([`FrameHeader::format`]); a region's payload is the
//! voxels, dense z,y,x order, little endian ([`RegionHeader`]).

use crate::{PROTOCOL_VERSION, ProtocolError};
use serde::{Deserialize, Serialize};
use voltile_core::{Dims, Region, VoxelType};

/// Magic of a frame message.
pub const FRAME_MAGIC: [u8; 4] = *b"VTFR";
/// Magic of a region message.
pub const REGION_MAGIC: [u8; 4] = *b"VTRG";
/// Largest accepted JSON header.
const MAX_HEADER: usize = 1 << 20;

/// Image encoding of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameFormat {
    Jpeg,
    Png,
}

impl FrameFormat {
    pub fn mime(self) -> &'static str {
        match self {
            FrameFormat::Jpeg => "image/jpeg",
            FrameFormat::Png => "image/png",
        }
    }
}

/// Time spent in each stage of producing a frame (the roam stages of seed §4.3), milliseconds.
/// A stage that did not run this frame (e.g. a cached region) is 0.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTimings {
    /// Reading the context and lens regions from the store.
    pub read_ms: f64,
    /// Handing the voxels to the renderer (building its volumes and skip grids).
    pub transfer_ms: f64,
    /// The lens region's 2D histogram (only when the scene's histogram follows the lens).
    pub histogram_ms: f64,
    pub render_ms: f64,
    pub encode_ms: f64,
    /// From the event that caused the frame being applied to the frame's rendering starting
    /// (waiting for the renderer and the render pool; includes the idle wait of a refinement).
    /// Not part of [`StageTimings::total_ms`], which sums the work.
    #[serde(default)]
    pub wait_ms: f64,
}

impl StageTimings {
    pub fn total_ms(&self) -> f64 {
        self.read_ms + self.transfer_ms + self.histogram_ms + self.render_ms + self.encode_ms
    }
}

/// Header of a frame message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameHeader {
    pub protocol: u32,
    /// Frame number on this connection, from 1.
    pub seq: u64,
    /// Scene revision the frame shows.
    pub rev: u64,
    pub width: u32,
    pub height: u32,
    pub format: FrameFormat,
    /// The last refinement for this revision (lossless, full quality); no better frame follows.
    pub refined: bool,
    /// Rendered right after a discrete event (a key press, a lens placed) with no further event
    /// queued, at the best quality the adaptive controller predicted to fit the server's roam
    /// budget (`Limits::roam_budget_ms`). When that is full quality the frame is lossless and
    /// `refined` too: the final frame itself, nothing follows. Otherwise a `refined` frame
    /// follows unless another event arrives first. False on interactive frames during a drag.
    #[serde(default)]
    pub settled: bool,
    /// Quality it was rendered at.
    pub image_scale: f32,
    pub samples_per_voxel: f32,
    /// Levels used for the context and the lens.
    pub context_level: usize,
    pub lens_level: Option<usize>,
    pub timings: StageTimings,
    /// Every volume the state asks for was drawn. False only in fixed-rate playback, for a
    /// frame drawn without a lens that was not loaded yet (`lens_level` is then `None`).
    #[serde(default = "drawn_whole")]
    pub complete: bool,
}

fn drawn_whole() -> bool {
    true
}

fn encode(magic: [u8; 4], header: &[u8], payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + header.len() + payload.len());
    out.extend_from_slice(&magic);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    out.extend_from_slice(payload);
    out
}

fn split<'a>(
    what: &'static str,
    magic: [u8; 4],
    bytes: &'a [u8],
) -> Result<(&'a [u8], &'a [u8]), ProtocolError> {
    let bad = |why: String| ProtocolError::Binary { what, why };
    if bytes.len() < 8 {
        return Err(bad(format!(
            "{} bytes, expected at least 8 (magic + header length)",
            bytes.len()
        )));
    }
    if bytes[0..4] != magic {
        return Err(bad(format!(
            "magic {:?}, expected {:?}",
            String::from_utf8_lossy(&bytes[0..4]),
            String::from_utf8_lossy(&magic)
        )));
    }
    let n = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]) as usize;
    if n > MAX_HEADER || 8 + n > bytes.len() {
        return Err(bad(format!(
            "header length {n} does not fit the {} bytes of the message",
            bytes.len()
        )));
    }
    Ok((&bytes[8..8 + n], &bytes[8 + n..]))
}

/// Encodes a frame message: header + image bytes.
pub fn encode_frame(header: &FrameHeader, image: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap_or_default();
    encode(FRAME_MAGIC, &h, image)
}

/// Decodes a frame message into its header and image bytes.
pub fn decode_frame(bytes: &[u8]) -> Result<(FrameHeader, &[u8]), ProtocolError> {
    let (h, payload) = split("frame", FRAME_MAGIC, bytes)?;
    let header: FrameHeader = serde_json::from_slice(h).map_err(|e| ProtocolError::Binary {
        what: "frame",
        why: format!("header: {e}"),
    })?;
    Ok((header, payload))
}

/// Header of a region message: which voxels the payload holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionHeader {
    pub protocol: u32,
    pub dataset: String,
    pub level: usize,
    pub t: u64,
    /// The region, in voxels of `level`.
    pub region: Region,
    pub dims: Dims,
    pub dtype: VoxelType,
}

impl RegionHeader {
    pub fn new(dataset: &str, level: usize, t: u64, region: Region, dtype: VoxelType) -> Self {
        RegionHeader {
            protocol: PROTOCOL_VERSION,
            dataset: dataset.to_string(),
            level,
            t,
            region,
            dims: region.dims(),
            dtype,
        }
    }

    /// Payload size the header promises.
    pub fn payload_bytes(&self) -> Option<u64> {
        self.dims
            .checked_voxels()?
            .checked_mul(self.dtype.size_bytes() as u64)
    }
}

/// Encodes a region message; `voxels` are little endian, z,y,x order.
pub fn encode_region(header: &RegionHeader, voxels: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).unwrap_or_default();
    encode(REGION_MAGIC, &h, voxels)
}

/// Decodes a region message, checking that the payload has the size its header promises.
pub fn decode_region(bytes: &[u8]) -> Result<(RegionHeader, &[u8]), ProtocolError> {
    let (h, payload) = split("region", REGION_MAGIC, bytes)?;
    let header: RegionHeader = serde_json::from_slice(h).map_err(|e| ProtocolError::Binary {
        what: "region",
        why: format!("header: {e}"),
    })?;
    if header.region.dims() != header.dims || header.region.is_empty() {
        return Err(ProtocolError::Binary {
            what: "region",
            why: format!(
                "region {} does not match dims {}",
                header.region, header.dims
            ),
        });
    }
    if header.payload_bytes() != Some(payload.len() as u64) {
        return Err(ProtocolError::Binary {
            what: "region",
            why: format!(
                "payload has {} bytes, {} {} needs {:?}",
                payload.len(),
                header.dims,
                header.dtype,
                header.payload_bytes()
            ),
        });
    }
    Ok((header, payload))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn frame_round_trip_and_truncation() {
        let h = FrameHeader {
            protocol: PROTOCOL_VERSION,
            seq: 7,
            rev: 3,
            width: 4,
            height: 2,
            format: FrameFormat::Png,
            refined: true,
            settled: false,
            image_scale: 1.0,
            samples_per_voxel: 2.0,
            context_level: 1,
            lens_level: Some(0),
            timings: StageTimings {
                render_ms: 3.5,
                ..Default::default()
            },
            complete: false,
        };
        let img = [1u8, 2, 3, 4, 5];
        let m = encode_frame(&h, &img);
        let (h2, p) = decode_frame(&m).unwrap();
        assert_eq!(h2, h);
        assert_eq!(p, &img);
        for cut in 0..m.len() - img.len() {
            assert!(decode_frame(&m[..cut]).is_err());
        }
        assert!(decode_region(&m).is_err());
    }

    #[test]
    fn region_payload_size_is_checked() {
        let r = Region::new([0, 0, 0], [2, 3, 4]);
        let h = RegionHeader::new("d", 0, 0, r, VoxelType::U16);
        let data = vec![0u8; 2 * 3 * 4 * 2];
        let m = encode_region(&h, &data);
        let (h2, p) = decode_region(&m).unwrap();
        assert_eq!(h2, h);
        assert_eq!(p.len(), data.len());
        assert!(decode_region(&m[..m.len() - 1]).is_err());
    }
}
