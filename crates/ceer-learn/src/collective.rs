//! Data-parallel training across processes (issue 20): the collective operations a run needs,
//! behind a trait so that this crate does not depend on MPI (`ceer-dist` implements it on
//! MPI; one process needs no implementation at all).
//!
//! The data-parallel scheme: a run's `E` environments are split into contiguous slices, one per
//! rank ([`env_slice`]), each environment keeping its global index (so its random streams, and
//! the set of environments, do not depend on the number of ranks). Every rank draws the same
//! global random numbers (action noise for all `E` environments, the minibatch permutation of
//! all `T × E` samples) and uses its own share of them; the observation normaliser's batch
//! moments, the advantage normalisation and each minibatch's gradient and loss terms are
//! summed over ranks ([`Collective::all_reduce_sum`]), so every rank applies the same Adam step
//! to the same weights. With the same global environments and minibatch partition a run on `N`
//! ranks therefore equals the one-process run up to the order of the floating-point sums.

use std::cell::Cell;
use std::ops::Range;
use std::time::Instant;

/// The collective operations of a data-parallel run (one process of it).
pub trait Collective {
    /// This process's rank, `0..size`.
    fn rank(&self) -> usize;
    /// The number of processes.
    fn size(&self) -> usize;
    /// Element-wise sum over ranks, in place; every rank gets the result.
    fn all_reduce_sum(&self, buf: &mut [f64]) -> Result<(), String>;
    /// Every rank's `value`, in rank order.
    fn all_gather_u64(&self, value: u64) -> Result<Vec<u64>, String>;
}

/// The contiguous slice of `global` environments that `rank` of `size` steps: the first
/// `global % size` ranks take one more.
pub fn env_slice(global: usize, rank: usize, size: usize) -> Range<usize> {
    let base = global / size;
    let extra = global % size;
    let start = rank * base + rank.min(extra);
    let len = base + usize::from(rank < extra);
    start..start + len
}

/// Where this process's environments sit in the run's global batch, and how to reach the
/// other ranks.
pub struct Distributed {
    /// The collective operations.
    pub collective: Box<dyn Collective>,
    /// The run's environments over all ranks.
    pub global_envs: usize,
    /// The global indices of this rank's environments.
    pub envs: Range<usize>,
    /// Every this many iterations the ranks compare a checksum of their weights (0: never).
    pub check_every: usize,
    /// Seconds spent in collective operations since [`Distributed::take_collective_s`].
    collective_s: Cell<f64>,
}

impl Distributed {
    /// The layout of `collective`'s rank in a run of `global_envs` environments.
    pub fn new(collective: Box<dyn Collective>, global_envs: usize, check_every: usize) -> Self {
        let envs = env_slice(global_envs, collective.rank(), collective.size());
        Self {
            collective,
            global_envs,
            envs,
            check_every,
            collective_s: Cell::new(0.0),
        }
    }

    /// Seconds spent waiting in and running collective operations since the last call (the
    /// all-reduce's share of an iteration, waiting for slower ranks included).
    pub fn take_collective_s(&self) -> f64 {
        self.collective_s.replace(0.0)
    }

    /// The local sample indices of a minibatch of global sample indices (`t × E + e`, storage
    /// order), in the minibatch's order: the samples of this rank's environments.
    pub fn local_indices(&self, global: &[usize], out: &mut Vec<usize>) {
        let (e_global, first, n_local) = (self.global_envs, self.envs.start, self.envs.len());
        out.clear();
        out.extend(global.iter().filter_map(|&g| {
            let (t, e) = (g / e_global, g % e_global);
            self.envs.contains(&e).then(|| t * n_local + (e - first))
        }));
    }

    /// Sums `buf` over ranks, with the operation named in the error.
    pub fn sum(&self, buf: &mut [f64], what: &str) -> crate::Result<()> {
        let start = Instant::now();
        let r = self
            .collective
            .all_reduce_sum(buf)
            .map_err(|e| crate::LearnError::Collective(format!("all-reduce of {what}: {e}")));
        self.collective_s
            .set(self.collective_s.get() + start.elapsed().as_secs_f64());
        r
    }

    /// Compares `checksum` (of this rank's weights) with every other rank's; an error names the
    /// ranks whose weights differ from rank 0's.
    pub fn check_agreement(&self, checksum: u64, iteration: usize) -> crate::Result<()> {
        let all = self
            .collective
            .all_gather_u64(checksum)
            .map_err(|e| crate::LearnError::Collective(format!("weight checksum: {e}")))?;
        let differ: Vec<usize> = (1..all.len()).filter(|&r| all[r] != all[0]).collect();
        if differ.is_empty() {
            return Ok(());
        }
        Err(crate::LearnError::Collective(format!(
            "after iteration {iteration} the weights of rank(s) {differ:?} differ from rank 0's \
             (checksums {all:016x?}): the ranks no longer train the same policy"
        )))
    }
}

/// FNV-1a over the bits of `tensors` (the weights' checksum of [`Distributed::check_agreement`]).
pub fn checksum(tensors: &[&[f32]]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for t in tensors {
        for x in t.iter() {
            for b in x.to_bits().to_le_bytes() {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    h
}

/// In-process ranks for tests: `size` threads that meet at each collective (a barrier), as MPI
/// processes would.
pub mod threads {
    use std::sync::{Arc, Barrier, Mutex};

    use super::Collective;

    struct Shared {
        barrier: Barrier,
        sum: Mutex<Vec<f64>>,
        gathered: Mutex<Vec<u64>>,
    }

    /// One thread's end of an in-process group.
    pub struct ThreadCollective {
        rank: usize,
        size: usize,
        shared: Arc<Shared>,
    }

    /// A group of `size` in-process ranks (hand one to each thread).
    pub fn group(size: usize) -> Vec<ThreadCollective> {
        let shared = Arc::new(Shared {
            barrier: Barrier::new(size),
            sum: Mutex::new(Vec::new()),
            gathered: Mutex::new(vec![0; size]),
        });
        (0..size)
            .map(|rank| ThreadCollective {
                rank,
                size,
                shared: shared.clone(),
            })
            .collect()
    }

    impl Collective for ThreadCollective {
        fn rank(&self) -> usize {
            self.rank
        }

        fn size(&self) -> usize {
            self.size
        }

        fn all_reduce_sum(&self, buf: &mut [f64]) -> Result<(), String> {
            let s = &self.shared;
            if self.rank == 0 {
                *s.sum.lock().map_err(|e| e.to_string())? = vec![0.0; buf.len()];
            }
            s.barrier.wait();
            // Rank order, as a deterministic reduction.
            for r in 0..self.size {
                if r == self.rank {
                    let mut sum = s.sum.lock().map_err(|e| e.to_string())?;
                    if sum.len() != buf.len() {
                        return Err(format!(
                            "rank {r} reduces {} values, rank 0 {}",
                            buf.len(),
                            sum.len()
                        ));
                    }
                    sum.iter_mut().zip(buf.iter()).for_each(|(a, b)| *a += b);
                }
                s.barrier.wait();
            }
            buf.copy_from_slice(&s.sum.lock().map_err(|e| e.to_string())?);
            s.barrier.wait();
            Ok(())
        }

        fn all_gather_u64(&self, value: u64) -> Result<Vec<u64>, String> {
            let s = &self.shared;
            s.gathered.lock().map_err(|e| e.to_string())?[self.rank] = value;
            s.barrier.wait();
            let all = s.gathered.lock().map_err(|e| e.to_string())?.clone();
            s.barrier.wait();
            Ok(all)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_slices_cover_the_batch_once() {
        for global in [1usize, 7, 64, 1000] {
            for size in 1..=5 {
                let mut next = 0;
                for rank in 0..size {
                    let s = env_slice(global, rank, size);
                    assert_eq!(s.start, next);
                    next = s.end;
                }
                assert_eq!(next, global);
            }
        }
    }

    #[test]
    fn local_indices_pick_this_ranks_samples_in_order() {
        let group = threads::group(2);
        let mut it = group.into_iter();
        let d = Distributed::new(Box::new(it.next().unwrap()), 5, 0);
        // rank 0 of 2 owns envs 0..3; global sample g = t * 5 + e.
        let mut out = Vec::new();
        d.local_indices(&[7, 3, 11, 5, 14], &mut out);
        // 7 = (t1, e2) -> 1*3+2 = 5; 3 = (t0, e3) not ours; 11 = (t2, e1) -> 7; 5 = (t1, e0) -> 3;
        // 14 = (t2, e4) not ours.
        assert_eq!(out, vec![5, 7, 3]);
    }
}
