//! How the ranks of a wall talk: the [`Fabric`] trait (the master's broadcast, the gather of
//! every rank's report at the master with a deadline, the agreement on a start or a stop, the
//! abort of the whole job, and the point-to-point messages of sort-last compositing, each with
//! a deadline), the one-process [`SingleProcess`], and with the `mpi` feature
//! [`crate::MpiFabric`].

use crate::WallError;
use std::time::Duration;

/// The collective steps of the wall's frame loop. Every rank calls each method in the same
/// order (they are collectives: a rank that skips one leaves the others waiting).
pub trait Fabric {
    /// This process's rank, 0 (the master) to `size() - 1`.
    fn rank(&self) -> usize;
    /// The job's rank count.
    fn size(&self) -> usize;
    /// The master's `bytes` on every rank (what other ranks pass in is replaced). The master
    /// waits at most `timeout` for the ranks to take them; then it names the ranks that did
    /// not ([`WallError::Unresponsive`]) and ends the job ([`Fabric::abort`]). The other
    /// ranks wait for the master as long as it takes (a wall waits for the next event).
    fn broadcast(&self, bytes: &mut Vec<u8>, timeout: Duration) -> Result<(), WallError>;
    /// Every rank's `report` at the master, in rank order; the other ranks get an empty list.
    /// The master waits at most `timeout` for the others, and then, as for
    /// [`Fabric::broadcast`], names the ranks still missing and ends the job.
    fn gather(&self, report: &[u8], timeout: Duration) -> Result<Vec<Vec<u8>>, WallError>;
    /// Waits until every rank has arrived, with each rank's `ok`: returns the lowest rank that
    /// was not ok, `None` when all were. Unbounded: for the start and the last meeting, where
    /// every rank is known to be alive.
    fn first_failure(&self, ok: bool) -> Result<Option<usize>, WallError>;
    /// Ends every rank of the job now, with exit status `code` (`MPI_Abort`): for a master that
    /// has lost a rank, after it said which.
    fn abort(&self, code: i32) -> !;
    /// Sends `bytes` to rank `peer` (messages from one rank to another arrive in the order
    /// sent). The send completes within `timeout` or fails: [`WallError::Silent`], with which
    /// the MPI fabric names the peer and ends the job.
    fn send(&self, peer: usize, bytes: &[u8], timeout: Duration) -> Result<(), WallError>;
    /// The next message from rank `peer`, waited for at most `timeout` (then, as for
    /// [`Fabric::send`], [`WallError::Silent`]).
    fn receive(&self, peer: usize, timeout: Duration) -> Result<Vec<u8>, WallError>;
    /// Every `(peer, bytes)` of `sends` sent and the next message from each rank of `from`
    /// received (in the order of `from`), all at once: no send waits for a receive, so ranks
    /// that exchange with each other all call it together. Within `timeout`, or, as for
    /// [`Fabric::send`], [`WallError::Silent`] naming a peer that did not answer.
    fn exchange(
        &self,
        sends: &[(usize, &[u8])],
        from: &[usize],
        timeout: Duration,
    ) -> Result<Vec<Vec<u8>>, WallError>;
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
    fn broadcast(&self, _bytes: &mut Vec<u8>, _timeout: Duration) -> Result<(), WallError> {
        Ok(())
    }
    fn gather(&self, report: &[u8], _timeout: Duration) -> Result<Vec<Vec<u8>>, WallError> {
        Ok(vec![report.to_vec()])
    }
    fn first_failure(&self, ok: bool) -> Result<Option<usize>, WallError> {
        Ok((!ok).then_some(0))
    }
    fn abort(&self, code: i32) -> ! {
        std::process::exit(code)
    }
    fn send(&self, peer: usize, _bytes: &[u8], _timeout: Duration) -> Result<(), WallError> {
        Err(no_peer(peer))
    }
    fn receive(&self, peer: usize, _timeout: Duration) -> Result<Vec<u8>, WallError> {
        Err(no_peer(peer))
    }
    fn exchange(
        &self,
        sends: &[(usize, &[u8])],
        from: &[usize],
        _timeout: Duration,
    ) -> Result<Vec<Vec<u8>>, WallError> {
        match sends.iter().map(|s| s.0).chain(from.iter().copied()).next() {
            Some(peer) => Err(no_peer(peer)),
            None => Ok(Vec::new()),
        }
    }
}

/// A job of one process has no other rank to talk to.
fn no_peer(peer: usize) -> WallError {
    WallError::Fabric(format!(
        "rank {peer} does not exist in a job of one process"
    ))
}

/// The master's end of a job that lost ranks: it logs which and ends every rank.
#[cfg(feature = "mpi")]
pub(crate) fn abort_unresponsive(fabric: &dyn Fabric, ranks: Vec<usize>, timeout: Duration) -> ! {
    crate::log_line(&format!(
        "error: {}",
        WallError::Unresponsive { ranks, timeout }
    ));
    fabric.abort(1)
}
