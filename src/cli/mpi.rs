//! The MPI process group of a data-parallel run (issue 20): built when `ceer` was compiled with
//! `--features mpi` and started by an MPI launcher; an error that says how to rebuild otherwise.

use std::time::Duration;

use anyhow::Result;
use ceer_learn::collective::Collective;

/// This process's collective operations (it was started by `mpirun` / `srun`).
#[cfg(feature = "mpi")]
pub fn collective(timeout: Duration) -> Result<Box<dyn Collective>> {
    let c = ceer_dist::MpiCollective::init(timeout)?;
    eprintln!(
        "mpi: rank {} of {} (collective timeout {:.0} s)",
        c.rank(),
        c.size(),
        timeout.as_secs_f64()
    );
    Ok(Box::new(c))
}

/// This process's collective operations: not available in a build without MPI.
#[cfg(not(feature = "mpi"))]
pub fn collective(_timeout: Duration) -> Result<Box<dyn Collective>> {
    Err(ceer_dist::DistError::NotBuiltWithMpi.into())
}
