//! What a wall's master (`voltile wall --scene URL`, rank 0) tells the server it follows after
//! each frame it presents: the frame, its revision and quality, and every rank's stage times
//! (read, transfer, render, sync, present), so that the server can show them
//! (`GET /api/scenes/{id}`) beside the master's own status line.

use serde::{Deserialize, Serialize};

/// Most ranks a status may list.
pub const MAX_WALL_RANKS: usize = 4096;
/// Longest wall name a status may carry, in bytes.
pub const MAX_WALL_NAME: usize = 256;

/// One rank's stage times of one frame, milliseconds, as the master logs them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RankTimings {
    pub rank: usize,
    /// Reading the frame's volumes from the store (0 when they were loaded already).
    pub read_ms: f64,
    /// Handing the voxels to the renderer, and moving the image strips of tiles that several
    /// ranks share to the rank that presents them.
    pub transfer_ms: f64,
    /// Ray casting and packing the rank's tiles.
    pub render_ms: f64,
    /// Making its tiles' pictures ready for their outputs before the barrier: a PNG encoded
    /// and written under a temporary name, a window's picture converted to its pixels.
    #[serde(default)]
    pub encode_ms: f64,
    /// At the swap barrier: from its report to the master's verdict (waiting for the slowest
    /// rank included).
    pub sync_ms: f64,
    /// After the barrier: its PNGs renamed to their numbered names, its windows' pictures
    /// copied to the screen.
    pub present_ms: f64,
}

/// A wall master's report of one presented frame (`{"type": "wall-status", "status": …}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallStatus {
    /// The wall's name (its configuration file's stem).
    pub wall: String,
    /// The master's frame number and the revision it showed.
    pub frame: u64,
    pub rev: u64,
    /// Rendered at the revision's full quality (else interactive).
    pub refined: bool,
    pub image_scale: f32,
    pub samples_per_voxel: f32,
    /// From the master's broadcast to every rank having presented.
    pub frame_ms: f64,
    /// The slowest rank's read + transfer + render + encode: its frame, up to the barrier.
    pub slowest_frame_ms: f64,
    /// From the revision reaching the master to every rank having presented it (the first
    /// frame of a revision only).
    #[serde(default)]
    pub event_to_present_ms: Option<f64>,
    pub ranks: Vec<RankTimings>,
}

impl WallStatus {
    /// Checks the sizes and that every time is a finite, non-negative number; the error says
    /// which field is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if self.wall.len() > MAX_WALL_NAME {
            return Err(format!(
                "wall name of {} bytes, at most {MAX_WALL_NAME}",
                self.wall.len()
            ));
        }
        if self.ranks.len() > MAX_WALL_RANKS {
            return Err(format!(
                "{} ranks, at most {MAX_WALL_RANKS}",
                self.ranks.len()
            ));
        }
        let time = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{name} {v} is not a time in milliseconds"))
            }
        };
        time("frame_ms", self.frame_ms)?;
        time("slowest_frame_ms", self.slowest_frame_ms)?;
        if let Some(e) = self.event_to_present_ms {
            time("event_to_present_ms", e)?;
        }
        for t in &self.ranks {
            let r = t.rank;
            time(&format!("rank {r} read_ms"), t.read_ms)?;
            time(&format!("rank {r} transfer_ms"), t.transfer_ms)?;
            time(&format!("rank {r} render_ms"), t.render_ms)?;
            time(&format!("rank {r} encode_ms"), t.encode_ms)?;
            time(&format!("rank {r} sync_ms"), t.sync_ms)?;
            time(&format!("rank {r} present_ms"), t.present_ms)?;
        }
        Ok(())
    }
}
