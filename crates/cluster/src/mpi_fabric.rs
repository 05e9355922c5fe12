//! The MPI fabric (feature `mpi`): rsmpi over the system's MPI (Debian's OpenMPI in CI).
//! `MPI_Init` when made, `MPI_Finalize` when dropped; a plain process without `mpirun` is a
//! job of one rank (an MPI singleton).

use crate::{Fabric, WallError};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::{Communicator, CommunicatorCollectives, Root};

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

impl Fabric for MpiFabric {
    fn rank(&self) -> usize {
        self.world.rank() as usize
    }

    fn size(&self) -> usize {
        self.world.size() as usize
    }

    fn broadcast(&self, bytes: &mut Vec<u8>) -> Result<(), WallError> {
        let root = self.world.process_at_rank(0);
        let mut len = bytes.len() as u64;
        root.broadcast_into(&mut len);
        let len = usize::try_from(len)
            .map_err(|_| WallError::Fabric(format!("a broadcast of {len} bytes")))?;
        bytes.resize(len, 0);
        root.broadcast_into(&mut bytes[..]);
        Ok(())
    }

    fn first_failure(&self, ok: bool) -> Result<Option<usize>, WallError> {
        let mine: i32 = if ok { i32::MAX } else { self.world.rank() };
        let mut lowest = i32::MAX;
        self.world
            .all_reduce_into(&mine, &mut lowest, SystemOperation::min());
        Ok((lowest != i32::MAX).then_some(lowest as usize))
    }
}
