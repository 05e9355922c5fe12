//! How the ranks of a wall talk: the [`Fabric`] trait (broadcast from the master, and the swap
//! barrier that also tells every rank whether all of them succeeded), the one-process
//! [`SingleProcess`], and with the `mpi` feature [`crate::MpiFabric`].

use crate::WallError;

/// The collective steps of the wall's frame loop. Every rank calls each method in the same
/// order (they are collectives: a rank that skips one leaves the others waiting).
pub trait Fabric {
    /// This process's rank, 0 (the master) to `size() - 1`.
    fn rank(&self) -> usize;
    /// The job's rank count.
    fn size(&self) -> usize;
    /// The master's `bytes` on every rank (what other ranks pass in is replaced).
    fn broadcast(&self, bytes: &mut Vec<u8>) -> Result<(), WallError>;
    /// Waits until every rank has arrived (the swap barrier), with each rank's `ok`: returns
    /// the lowest rank that was not ok, `None` when all were.
    fn first_failure(&self, ok: bool) -> Result<Option<usize>, WallError>;
}

/// A wall of one process: every tile renders here, and the collectives are trivial.
#[derive(Debug, Default, Clone, Copy)]
pub struct SingleProcess;

impl Fabric for SingleProcess {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn broadcast(&self, _bytes: &mut Vec<u8>) -> Result<(), WallError> {
        Ok(())
    }
    fn first_failure(&self, ok: bool) -> Result<Option<usize>, WallError> {
        Ok((!ok).then_some(0))
    }
}
