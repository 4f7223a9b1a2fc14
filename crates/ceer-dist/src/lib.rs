//! Data-parallel training across processes and nodes (issue 20): [`ceer_learn::collective`]'s
//! operations on MPI (Open MPI through rsmpi, `--features mpi`), for runs started with
//! `mpirun -np N ceer train …` or Slurm's `srun`.
//!
//! Faults: every collective is non-blocking with a deadline. A rank that has not joined within
//! the timeout (it died or hangs) is found by a check-in round (every live rank reports to rank
//! 0, which names the ranks that did not), the error is printed and the whole job is stopped
//! with `MPI_Abort` (a dead rank usually makes `mpirun` stop the job first, naming it too).

use std::time::Duration;

/// The number of processes of the MPI job that started this process, read from the
/// launcher's environment: Open MPI's `mpirun` (`OMPI_COMM_WORLD_SIZE`), a PMI launcher
/// (`PMI_SIZE`), or Slurm's `srun` (`SLURM_STEP_NUM_TASKS`, the tasks of this job step: `srun
/// --mpi=pmix` sets neither of the others); `None` when no launcher started it. A job of one
/// process runs as a plain single-process run. The batch script of a Slurm job is not a
/// multi-task step, so `ceer` run directly in it (not through `srun` or `mpirun`) is one process.
pub fn launch_size() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "SLURM_STEP_NUM_TASKS"]
        .iter()
        .find_map(|v| std::env::var(v).ok()?.trim().parse().ok())
}

/// What can go wrong setting up a data-parallel run.
#[derive(Debug, thiserror::Error)]
pub enum DistError {
    /// This binary was built without MPI.
    #[error(
        "this process was started by an MPI launcher, but ceer was built without MPI: rebuild \
         with `cargo build --release --features mpi` (needs libopenmpi-dev and libclang-dev)"
    )]
    NotBuiltWithMpi,
    /// MPI could not be initialised.
    #[error("MPI could not be initialised (already initialised, or no MPI runtime)")]
    Init,
}

/// The default deadline of one collective operation.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(120);

#[cfg(feature = "mpi")]
pub use backend::MpiCollective;

#[cfg(feature = "mpi")]
mod backend {
    use std::time::{Duration, Instant};

    use ceer_learn::collective::Collective;
    use mpi::collective::SystemOperation;
    use mpi::environment::Universe;
    use mpi::topology::SimpleCommunicator;
    use mpi::traits::*;

    use super::DistError;

    /// The tag of the check-in round after a timeout.
    const CHECK_IN_TAG: i32 = 7_077;
    /// How long rank 0 collects check-ins after a timeout.
    const CHECK_IN_GRACE: Duration = Duration::from_secs(3);

    /// One process of an MPI job (`MPI_COMM_WORLD`); MPI is finalised when it is dropped.
    pub struct MpiCollective {
        // Declared before `universe` so that it is dropped first.
        world: SimpleCommunicator,
        _universe: Universe,
        timeout: Duration,
    }

    impl MpiCollective {
        /// Initialises MPI; each collective then waits at most `timeout`.
        pub fn init(timeout: Duration) -> Result<Self, DistError> {
            let universe = mpi::initialize().ok_or(DistError::Init)?;
            Ok(Self {
                world: universe.world(),
                _universe: universe,
                timeout,
            })
        }

        /// Polls `test` until it reports completion or the deadline passes; then runs the
        /// check-in round and stops the job (never returns in that case).
        fn wait(&self, what: &str, mut done: impl FnMut() -> bool) {
            let start = Instant::now();
            let mut spins = 0u32;
            while !done() {
                if start.elapsed() > self.timeout {
                    self.stop_naming_missing(what);
                }
                spins += 1;
                // Spin briefly (a minibatch's all-reduce is sub-millisecond), then sleep so
                // that a waiting rank leaves the core to an oversubscribed neighbour.
                if spins > 200 {
                    std::thread::sleep(Duration::from_micros(50));
                }
            }
        }

        /// Waits for the non-blocking `req` ([`Self::wait`]: a deadline, then the check-in).
        fn wait_for<'a, D: ?Sized, S: mpi::request::Scope<'a>>(
            &self,
            what: &str,
            req: mpi::request::Request<'a, D, S>,
        ) {
            let mut req = Some(req);
            self.wait(what, || match req.take() {
                Some(r) => match r.test() {
                    Ok(_) => true,
                    Err(r) => {
                        req = Some(r);
                        false
                    }
                },
                None => true,
            });
        }

        /// After a timeout: every live rank reports to rank 0, which names the ranks that did
        /// not; then the job is aborted.
        fn stop_naming_missing(&self, what: &str) -> ! {
            let (rank, size) = (self.world.rank(), self.world.size());
            let secs = self.timeout.as_secs_f64();
            if rank == 0 {
                let mut arrived = vec![false; size as usize];
                arrived[0] = true;
                let mut bufs = vec![0i32; size as usize];
                mpi::request::scope(|scope| {
                    let mut pending: Vec<_> = bufs
                        .iter_mut()
                        .enumerate()
                        .skip(1)
                        .map(|(r, b)| {
                            let req = self
                                .world
                                .process_at_rank(r as i32)
                                .immediate_receive_into_with_tag(scope, b, CHECK_IN_TAG);
                            (r, Some(req))
                        })
                        .collect();
                    let start = Instant::now();
                    while start.elapsed() < CHECK_IN_GRACE {
                        for (r, slot) in pending.iter_mut() {
                            if let Some(req) = slot.take() {
                                match req.test() {
                                    Ok(_) => arrived[*r] = true,
                                    Err(req) => *slot = Some(req),
                                }
                            }
                        }
                        if arrived.iter().all(|a| *a) {
                            break;
                        }
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    let missing: Vec<usize> = (0..size as usize).filter(|&r| !arrived[r]).collect();
                    if missing.is_empty() {
                        eprintln!(
                            "error: data-parallel run: the {what} did not complete within \
                             {secs:.0} s although every rank answered; stopping the job"
                        );
                    } else {
                        eprintln!(
                            "error: data-parallel run: rank(s) {missing:?} did not reach the \
                             {what} within {secs:.0} s (died or hung); stopping the job"
                        );
                    }
                    // Aborting inside the scope: the pending requests are never completed.
                    self.world.abort(3);
                });
            } else {
                let me = [rank];
                mpi::request::scope(|scope| {
                    let _req = self.world.process_at_rank(0).immediate_send_with_tag(
                        scope,
                        &me[..],
                        CHECK_IN_TAG,
                    );
                    // Rank 0 aborts the job after its grace period; if it does not, rank 0 is
                    // the one that stopped answering.
                    std::thread::sleep(CHECK_IN_GRACE * 2);
                    eprintln!(
                        "error: data-parallel run: rank {rank}: the {what} did not complete \
                         within {secs:.0} s and rank 0 did not answer (rank 0 died or hung); \
                         stopping the job"
                    );
                    self.world.abort(3);
                });
            }
            std::process::abort()
        }
    }

    impl Collective for MpiCollective {
        fn rank(&self) -> usize {
            self.world.rank() as usize
        }

        fn size(&self) -> usize {
            self.world.size() as usize
        }

        fn all_reduce_sum(&self, buf: &mut [f64]) -> Result<(), String> {
            let send = buf.to_vec();
            mpi::request::scope(|scope| {
                let req = self.world.immediate_all_reduce_into(
                    scope,
                    &send[..],
                    buf,
                    SystemOperation::sum(),
                );
                self.wait_for("all-reduce", req);
            });
            Ok(())
        }

        fn all_gather_u64(&self, value: u64) -> Result<Vec<u64>, String> {
            let mut all = vec![0u64; self.size()];
            let send = [value];
            mpi::request::scope(|scope| {
                let req = self
                    .world
                    .immediate_all_gather_into(scope, &send[..], &mut all[..]);
                self.wait_for("weight-checksum all-gather", req);
            });
            Ok(all)
        }
    }
}
