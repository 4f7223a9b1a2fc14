//! Empirical observation normalisation with running mean and variance.

use serde::{Deserialize, Serialize};

use crate::collective::Distributed;

/// Running per-feature mean/variance (Chan et al. parallel update, f64 accumulators).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningNorm {
    /// Number of samples seen.
    pub count: f64,
    /// Per-feature mean.
    pub mean: Vec<f64>,
    /// Per-feature sum of squared deviations (M2); variance = m2 / count.
    pub m2: Vec<f64>,
    /// Added to the standard deviation before dividing.
    pub eps: f64,
    /// Per-feature factor applied after normalising (all 1 when empty, as in checkpoints
    /// written before it existed). 0 hides a feature from the network: a teacher whose actor
    /// is weaned off a privileged input its student cannot estimate ([`RunningNorm::set_gain`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub gain: Vec<f64>,
}

impl RunningNorm {
    /// A normaliser for `dim` features that has seen nothing (identity until updated).
    pub fn new(dim: usize) -> Self {
        Self {
            count: 0.0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
            eps: 1e-2,
            gain: Vec::new(),
        }
    }

    /// Feature count.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Population variance of each feature.
    pub fn variance(&self) -> Vec<f64> {
        let c = self.count.max(1.0);
        self.m2.iter().map(|m| m / c).collect()
    }

    /// Adds a batch of rows `[n, dim]`.
    pub fn update(&mut self, batch: &[f32]) {
        let d = self.dim();
        let n = batch.len() / d;
        if n == 0 {
            return;
        }
        let (bmean, bm2) = batch_moments(batch, d);
        self.merge(n as f64, &bmean, &bm2);
    }

    /// [`RunningNorm::update`] with the batch of every rank of a data-parallel run: the
    /// batch's count, mean and centred second moment over all ranks (two all-reduces), merged
    /// as one batch, so every rank's normaliser stays the same.
    pub fn update_distributed(&mut self, batch: &[f32], d: &Distributed) -> crate::Result<()> {
        let dim = self.dim();
        let n = batch.len() / dim;
        let mut sums = vec![0.0f64; dim + 1];
        sums[0] = n as f64;
        for row in batch.chunks_exact(dim) {
            for (s, &x) in sums[1..].iter_mut().zip(row) {
                *s += x as f64;
            }
        }
        d.sum(&mut sums, "the observation normaliser's batch mean")?;
        let nb = sums[0];
        if nb == 0.0 {
            return Ok(());
        }
        let bmean: Vec<f64> = sums[1..].iter().map(|s| s / nb).collect();
        let mut bm2 = vec![0.0f64; dim];
        for row in batch.chunks_exact(dim) {
            for ((m, &x), mu) in bm2.iter_mut().zip(row).zip(&bmean) {
                *m += (x as f64 - mu).powi(2);
            }
        }
        d.sum(&mut bm2, "the observation normaliser's batch variance")?;
        self.merge(nb, &bmean, &bm2);
        Ok(())
    }

    /// Merges a batch of `nb` rows with mean `bmean` and centred second moment `bm2` (Chan).
    fn merge(&mut self, nb: f64, bmean: &[f64], bm2: &[f64]) {
        let total = self.count + nb;
        for j in 0..self.dim() {
            let delta = bmean[j] - self.mean[j];
            self.mean[j] += delta * nb / total;
            self.m2[j] += bm2[j] + delta * delta * self.count * nb / total;
        }
        self.count = total;
    }

    /// Fixes features `indices` at mean 0 and standard deviation `std` (their statistics are
    /// overwritten, so call it after every [`RunningNorm::update`]): for inputs with a known
    /// physical scale that are zero for long stretches of training, where a running estimate
    /// would divide the first non-zero values by a near-zero deviation.
    pub fn pin(&mut self, indices: &[usize], std: f64) {
        let count = self.count.max(1.0);
        for &j in indices {
            self.mean[j] = 0.0;
            self.m2[j] = count * std * std;
        }
    }

    /// Sets the gain of features `indices` to `gain` (the others keep theirs, 1 by default).
    pub fn set_gain(&mut self, indices: &[usize], gain: f64) {
        if self.gain.len() != self.dim() {
            self.gain = vec![1.0; self.dim()];
        }
        for &j in indices {
            self.gain[j] = gain;
        }
        if self.gain.iter().all(|&g| g == 1.0) {
            self.gain.clear();
        }
    }

    /// The gain of feature `j` (1 unless set).
    pub fn gain_of(&self, j: usize) -> f64 {
        self.gain.get(j).copied().unwrap_or(1.0)
    }

    /// Per-feature multipliers `gain / (std + eps)` of the normalisation
    /// `x_n = (x − mean) · scale`.
    pub fn scales(&self) -> Vec<f64> {
        self.variance()
            .iter()
            .enumerate()
            .map(|(j, v)| self.gain_of(j) / (v.sqrt() + self.eps))
            .collect()
    }

    /// Normalises rows `[n, dim]` in place: `gain · (x − mean) / (std + eps)`; identity before
    /// any update.
    pub fn normalize(&self, x: &mut [f32]) {
        if self.count == 0.0 {
            return;
        }
        let d = self.dim();
        let scale = self.scales();
        for row in x.chunks_mut(d) {
            for j in 0..d {
                row[j] = ((row[j] as f64 - self.mean[j]) * scale[j]) as f32;
            }
        }
    }
}

fn batch_moments(batch: &[f32], d: usize) -> (Vec<f64>, Vec<f64>) {
    let n = (batch.len() / d) as f64;
    let mut mean = vec![0.0; d];
    for row in batch.chunks(d) {
        for j in 0..d {
            mean[j] += row[j] as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut m2 = vec![0.0; d];
    for row in batch.chunks(d) {
        for j in 0..d {
            let e = row[j] as f64 - mean[j];
            m2[j] += e * e;
        }
    }
    (mean, m2)
}
