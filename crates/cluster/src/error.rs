//! The wall's one error type. A configuration error names the file and the field; a runtime
//! error names the rank.

use std::path::PathBuf;
use thiserror::Error;

/// Errors of a wall: its configuration, the rank count, rendering and presenting.
#[derive(Debug, Error)]
pub enum WallError {
    /// The wall file could not be read.
    #[error("{}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The wall file is not valid TOML or not of the expected shape.
    #[error("{}: {why}", path.display())]
    Syntax { path: PathBuf, why: String },
    /// A field of the wall file has an unusable value.
    #[error("{}: {field}: {why}", path.display())]
    Field {
        path: PathBuf,
        field: String,
        why: String,
    },
    /// The job's rank count does not match the wall's mapping.
    #[error(
        "{}: the wall is driven by {expected} ranks (its `ranks`, or its mapping's highest rank + 1), but this job has {world} (run it with mpirun -np {expected})",
        path.display()
    )]
    RankCount {
        path: PathBuf,
        expected: usize,
        world: usize,
    },
    /// The data of a frame could not be opened.
    #[error("rank {rank}: {why}")]
    Data { rank: usize, why: String },
    /// A tile could not be rendered.
    #[error("rank {rank}, tile {tile:?}: {source}")]
    Render {
        rank: usize,
        tile: String,
        source: voltile_view::ViewError,
    },
    /// The strip of a tile that another of its ranks renders did not come, or came wrong.
    #[error("rank {rank}, tile {tile:?}: the strip of rank {from}: {why}")]
    Strip {
        rank: usize,
        tile: String,
        from: usize,
        why: String,
    },
    /// A tile's frame could not be written.
    #[error("rank {rank}: presenting tile {tile:?}: {why}")]
    Present {
        rank: usize,
        tile: String,
        why: String,
    },
    /// This rank could not start (its wall file, its rank count, its store).
    #[error("{0}")]
    Setup(String),
    /// Another rank could not start, so this one stops too.
    #[error("rank {rank} could not start; rank {this} stops too")]
    PeerSetup { rank: usize, this: usize },
    /// An error that this rank has logged already, after which all ranks stopped together
    /// ([`crate::stop_together`]): not to be printed again.
    #[error("{0}")]
    Reported(Box<WallError>),
    /// Another rank failed, so this one stops too.
    #[error("rank {rank} failed at revision {rev}; rank {this} stops too")]
    Peer { rank: usize, rev: u64, this: usize },
    /// The master stopped the wall with an error.
    #[error("the master (rank 0) stopped the wall: {0}")]
    Master(String),
    /// Ranks that did not answer the master in time (killed, stopped or hung): the master
    /// names them and ends the job.
    #[error(
        "rank {} did not answer the master within {:.1} s (killed, stopped or hung); the wall stops",
        ranks.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(", "),
        timeout.as_secs_f64()
    )]
    Unresponsive {
        ranks: Vec<usize>,
        timeout: std::time::Duration,
    },
    /// A rank waited for another in a point-to-point step (sort-last compositing) and heard
    /// nothing in time.
    #[error(
        "rank {this}: rank {peer} did not answer within {:.1} s (killed, stopped or hung); the job stops",
        timeout.as_secs_f64()
    )]
    Silent {
        this: usize,
        peer: usize,
        timeout: std::time::Duration,
    },
    /// A rank of a sort-last render failed (its message says why), so every rank stops.
    #[error("rank {rank} failed: {why}")]
    Failed { rank: usize, why: String },
    /// The message passing itself failed.
    #[error("fabric: {0}")]
    Fabric(String),
}

impl WallError {
    /// Whether the error was logged already ([`WallError::Reported`]).
    pub fn is_reported(&self) -> bool {
        matches!(self, WallError::Reported(_))
    }
}
