//! The MPI fabric (feature `mpi`): rsmpi over the system's MPI (Debian's OpenMPI in CI).
//! `MPI_Init` when made, `MPI_Finalize` when dropped; a plain process without `mpirun` is a
//! job of one rank (an MPI singleton).

use crate::fabric::abort_unresponsive;
use crate::{Fabric, WallError};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::{Communicator, CommunicatorCollectives, Destination, MatchedReceiveVec, Source};
use std::time::{Duration, Instant};

/// The wall's collectives over `MPI_COMM_WORLD`.
pub struct MpiFabric {
    world: SimpleCommunicator,
    // Dropped last: finalizes MPI.
    _universe: mpi::environment::Universe,
}

impl std::fmt::Debug for MpiFabric {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MpiFabric")
            .field("rank", &self.world.rank())
            .field("size", &self.world.size())
            .finish()
    }
}

impl MpiFabric {
    /// Initializes MPI (once per process).
    pub fn init() -> Result<MpiFabric, WallError> {
        let universe = mpi::initialize()
            .ok_or_else(|| WallError::Fabric("MPI was initialized already".into()))?;
        let world = universe.world();
        Ok(MpiFabric {
            world,
            _universe: universe,
        })
    }
}

/// Message tags: the master's broadcast, the ranks' reports, point to point (sort-last).
const TAG_BROADCAST: i32 = 11;
const TAG_REPORT: i32 = 12;
const TAG_P2P: i32 = 13;

/// Polls `probe` until it yields something: a short spin, then naps that grow to half a
/// millisecond, so that a rank waiting for the next event costs no CPU (a blocking MPI
/// collective spins, which on an oversubscribed node starves the ranks that work). `None` once
/// `deadline` has passed.
fn poll_until<T>(deadline: Option<Instant>, probe: impl FnMut() -> Option<T>) -> Option<T> {
    poll_spinning(deadline, Duration::from_micros(200), probe)
}

/// How long a point-to-point step polls without napping: compositing's waits are short (every
/// rank is ready when they start), and a large message moves only while both ends call into
/// MPI, so napping between polls would stretch each transfer by the naps. Longer waits (the
/// meeting before compositing, a stopped rank) nap as [`poll_until`] does.
const P2P_SPIN: Duration = Duration::from_millis(50);

/// [`poll_until`] yielding between polls for `spin` before it naps.
fn poll_spinning<T>(
    deadline: Option<Instant>,
    spin: Duration,
    mut probe: impl FnMut() -> Option<T>,
) -> Option<T> {
    let start = Instant::now();
    let mut nap = Duration::from_micros(10);
    loop {
        if let Some(t) = probe() {
            return Some(t);
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            return None;
        }
        if start.elapsed() < spin {
            std::thread::yield_now();
        } else {
            std::thread::sleep(nap);
            nap = (nap * 2).min(Duration::from_micros(500));
        }
    }
}

impl Fabric for MpiFabric {
    fn rank(&self) -> usize {
        self.world.rank() as usize
    }

    fn size(&self) -> usize {
        self.world.size() as usize
    }

    /// Point to point from the master (non-blocking sends, completed within `timeout`),
    /// received by polling: see [`poll_until`].
    fn broadcast(&self, bytes: &mut Vec<u8>, timeout: Duration) -> Result<(), WallError> {
        if self.world.rank() != 0 {
            let master = self.world.process_at_rank(0);
            let probed = poll_until(None, || {
                master.immediate_matched_probe_with_tag(TAG_BROADCAST)
            });
            if let Some(m) = probed {
                *bytes = m.matched_receive_vec::<u8>().0;
            }
            return Ok(());
        }
        let deadline = Instant::now() + timeout;
        let buf: &[u8] = &bytes[..];
        mpi::request::scope(|scope| {
            let mut pending: Vec<_> = (1..self.world.size())
                .map(|r| {
                    let p = self.world.process_at_rank(r);
                    (
                        r as usize,
                        p.immediate_send_with_tag(scope, buf, TAG_BROADCAST),
                    )
                })
                .collect();
            let done = poll_until(Some(deadline), || {
                pending = std::mem::take(&mut pending)
                    .into_iter()
                    .filter_map(|(r, req)| req.test().err().map(|req| (r, req)))
                    .collect();
                pending.is_empty().then_some(())
            });
            if done.is_none() {
                // Still inside the scope of the sends: the job ends here.
                let ranks = pending.iter().map(|(r, _)| *r).collect();
                abort_unresponsive(self, ranks, timeout);
            }
        });
        Ok(())
    }

    fn gather(&self, report: &[u8], timeout: Duration) -> Result<Vec<Vec<u8>>, WallError> {
        if self.world.rank() != 0 {
            self.world
                .process_at_rank(0)
                .send_with_tag(report, TAG_REPORT);
            return Ok(Vec::new());
        }
        let n = self.world.size() as usize;
        let mut got: Vec<Option<Vec<u8>>> = vec![None; n];
        got[0] = Some(report.to_vec());
        let deadline = Instant::now() + timeout;
        let all = poll_until(Some(deadline), || {
            for (r, slot) in got.iter_mut().enumerate().skip(1) {
                if slot.is_none()
                    && let Some(m) = self
                        .world
                        .process_at_rank(r as i32)
                        .immediate_matched_probe_with_tag(TAG_REPORT)
                {
                    *slot = Some(m.matched_receive_vec::<u8>().0);
                }
            }
            got.iter().all(Option::is_some).then_some(())
        });
        if all.is_none() {
            let ranks = (0..n).filter(|&r| got[r].is_none()).collect();
            abort_unresponsive(self, ranks, timeout);
        }
        Ok(got.into_iter().flatten().collect())
    }

    fn first_failure(&self, ok: bool) -> Result<Option<usize>, WallError> {
        let mine: i32 = if ok { i32::MAX } else { self.world.rank() };
        let mut lowest = i32::MAX;
        self.world
            .all_reduce_into(&mine, &mut lowest, SystemOperation::min());
        Ok((lowest != i32::MAX).then_some(lowest as usize))
    }

    fn abort(&self, code: i32) -> ! {
        self.world.abort(code)
    }

    /// A non-blocking send completed by polling within `timeout`.
    fn send(&self, peer: usize, bytes: &[u8], timeout: Duration) -> Result<(), WallError> {
        let p = self.peer(peer)?;
        let deadline = Instant::now() + timeout;
        mpi::request::scope(|scope| {
            let mut req = Some(p.immediate_send_with_tag(scope, bytes, TAG_P2P));
            let done = poll_spinning(Some(deadline), P2P_SPIN, || {
                req = req.take().and_then(|r| r.test().err());
                req.is_none().then_some(())
            });
            if done.is_none() {
                // Still inside the scope of the send: the job ends here.
                self.abort_silent(peer, timeout);
            }
        });
        Ok(())
    }

    /// Probed for by polling until `timeout`.
    fn receive(&self, peer: usize, timeout: Duration) -> Result<Vec<u8>, WallError> {
        let p = self.peer(peer)?;
        let deadline = Instant::now() + timeout;
        match poll_spinning(Some(deadline), P2P_SPIN, || {
            p.immediate_matched_probe_with_tag(TAG_P2P)
        }) {
            Some(m) => Ok(m.matched_receive_vec::<u8>().0),
            None => self.abort_silent(peer, timeout),
        }
    }

    /// Every send posted first, then the sends and the receives polled until `timeout`.
    fn exchange(
        &self,
        sends: &[(usize, &[u8])],
        from: &[usize],
        timeout: Duration,
    ) -> Result<Vec<Vec<u8>>, WallError> {
        let to: Vec<_> = sends
            .iter()
            .map(|&(peer, _)| self.peer(peer))
            .collect::<Result<_, _>>()?;
        let sources: Vec<_> = from
            .iter()
            .map(|&peer| self.peer(peer))
            .collect::<Result<_, _>>()?;
        let deadline = Instant::now() + timeout;
        mpi::request::scope(|scope| {
            let mut reqs: Vec<_> = to
                .iter()
                .zip(sends)
                .map(|(p, (_, bytes))| Some(p.immediate_send_with_tag(scope, *bytes, TAG_P2P)))
                .collect();
            let mut got: Vec<Option<Vec<u8>>> = vec![None; from.len()];
            let done = poll_spinning(Some(deadline), P2P_SPIN, || {
                for r in reqs.iter_mut() {
                    *r = r.take().and_then(|r| r.test().err());
                }
                for (slot, p) in got.iter_mut().zip(&sources) {
                    if slot.is_none()
                        && let Some(m) = p.immediate_matched_probe_with_tag(TAG_P2P)
                    {
                        *slot = Some(m.matched_receive_vec::<u8>().0);
                    }
                }
                (reqs.iter().all(Option::is_none) && got.iter().all(Option::is_some)).then_some(())
            });
            if done.is_none() {
                // The first peer still owed a send or a message; still inside the scope of the
                // sends: the job ends here.
                let silent = reqs
                    .iter()
                    .zip(sends)
                    .find(|(r, _)| r.is_some())
                    .map(|(_, s)| s.0)
                    .or_else(|| {
                        from.iter()
                            .zip(&got)
                            .find(|(_, g)| g.is_none())
                            .map(|(p, _)| *p)
                    })
                    .unwrap_or(0);
                self.abort_silent(silent, timeout);
            }
            Ok(got.into_iter().flatten().collect())
        })
    }
}

impl MpiFabric {
    /// Rank `peer` of the world, refused when it is this rank or not in the job.
    fn peer(&self, peer: usize) -> Result<mpi::topology::Process<'_>, WallError> {
        let n = self.world.size() as usize;
        if peer >= n || peer == self.world.rank() as usize {
            return Err(WallError::Fabric(format!(
                "rank {}: no peer rank {peer} in a job of {n}",
                self.world.rank()
            )));
        }
        Ok(self.world.process_at_rank(peer as i32))
    }

    /// Logs that `peer` did not answer this rank within `timeout`, and ends the job.
    fn abort_silent(&self, peer: usize, timeout: Duration) -> ! {
        crate::log_line(&format!(
            "error: {}",
            WallError::Silent {
                this: self.world.rank() as usize,
                peer,
                timeout,
            }
        ));
        self.abort(1)
    }
}
