//! The MPI process group of a data-parallel run (issue 20): built when `ceer` was compiled with
//! `--features mpi` and started by an MPI launcher; an error that says how to rebuild otherwise.

use std::time::Duration;

use anyhow::Result;
use ceer_learn::collective::Collective;
use clap::Args;

/// The data-parallel flags of the training commands (used only under an MPI launcher).
#[derive(Args, Debug, Clone, Copy)]
pub struct MpiArgs {
    /// Under an MPI launcher (`mpirun -np N`, `srun`): seconds a rank waits in one collective
    /// before the run stops, naming the ranks that did not arrive.
    #[arg(long, default_value_t = 120)]
    pub mpi_timeout_s: u64,
    /// Under an MPI launcher: every this many iterations the ranks compare a checksum of their
    /// weights and stop, naming the rank that differs (0: never).
    #[arg(long, default_value_t = 10)]
    pub mpi_check_every: usize,
}

/// Whether an MPI launcher started this process as one of several ranks.
pub fn launched() -> bool {
    ceer_dist::launch_size().is_some_and(|n| n > 1)
}

impl MpiArgs {
    /// This process's collectives when it is one of several ranks, `None` in a plain run.
    pub fn collective_if_launched(&self) -> Result<Option<Box<dyn Collective>>> {
        if !launched() {
            return Ok(None);
        }
        collective(Duration::from_secs(self.mpi_timeout_s.max(1))).map(Some)
    }
}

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
