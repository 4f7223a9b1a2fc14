//! Left–right symmetry for PPO: the mirror loss of rsl_rl's symmetry extension (Mittal et al.,
//! "Symmetry considerations for learning task symmetric robot policies", ICRA 2024), on the
//! fused engine.
//!
//! A task with a mirror plane (a humanoid's sagittal plane) gives a map `M_o` on the actor
//! observation and `M_a` on the action such that the mirror image of a good action is a good
//! action in the mirrored state. The loss
//!
//! ```text
//! L_sym = c · mean_{i,j} ( μ(M_o o_i)_j − [M_a μ(o_i)]_j )²
//! ```
//!
//! pulls the policy mean towards equivariance; as in rsl_rl the target `M_a μ(o_i)` is a
//! constant (stop-gradient), so only the mirrored forward pass is differentiated.
//!
//! Observations reach the update normalised (`(x − mean) / (std + eps)`), so the observation map
//! is applied in normalised coordinates: `o'_i = scale_i · o[src_i] + offset_i`, from the
//! signed permutation on raw values and the normaliser's statistics ([`NormalizedMirror::new`]).

use serde::{Deserialize, Serialize};

use crate::normalizer::RunningNorm;

/// `out[i] = sign[i] · in[src[i]]` (a signed permutation, usually an involution).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SignedMap {
    /// Source index of each output value.
    pub src: Vec<usize>,
    /// Sign of each output value (±1).
    pub sign: Vec<f32>,
}

impl SignedMap {
    /// Width.
    pub fn len(&self) -> usize {
        self.src.len()
    }

    /// Whether it maps nothing.
    pub fn is_empty(&self) -> bool {
        self.src.is_empty()
    }

    /// Checks that the map has `width` entries, each reading an index below `width`.
    pub fn check(&self, width: usize, what: &str) -> Result<(), String> {
        if self.src.len() != width || self.sign.len() != width {
            return Err(format!(
                "the {what} mirror has {} sources and {} signs for {width} values",
                self.src.len(),
                self.sign.len()
            ));
        }
        if let Some(i) = self.src.iter().position(|&s| s >= width) {
            return Err(format!(
                "the {what} mirror reads value {} at {i}, beyond the {width} values",
                self.src[i]
            ));
        }
        Ok(())
    }

    /// Mirrors every `len()`-wide row of `rows` into `out`.
    pub fn apply_rows(&self, rows: &[f32], out: &mut Vec<f32>) {
        out.resize(rows.len(), 0.0);
        let w = self.len();
        for (r, o) in rows.chunks_exact(w).zip(out.chunks_exact_mut(w)) {
            for ((o, &s), &g) in o.iter_mut().zip(&self.src).zip(&self.sign) {
                *o = g * r[s];
            }
        }
    }
}

/// A task's mirror: on the actor observation and on the action.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mirror {
    /// On the (raw) actor observation.
    pub obs: SignedMap,
    /// On the action.
    pub action: SignedMap,
}

impl Mirror {
    /// Checks both maps' widths against the task's.
    pub fn check(&self, obs_dim: usize, action_dim: usize) -> Result<(), String> {
        self.obs.check(obs_dim, "observation")?;
        self.action.check(action_dim, "action")
    }
}

/// The observation mirror in the normaliser's coordinates: `o'_i = scale_i · o[src_i] +
/// offset_i`.
#[derive(Clone, Debug, PartialEq)]
pub struct NormalizedMirror {
    src: Vec<usize>,
    scale: Vec<f32>,
    offset: Vec<f32>,
}

impl NormalizedMirror {
    /// The map `n(M x)` expressed on `n(x)`, for the normaliser `norm` (or none: the raw map).
    pub fn new(map: &SignedMap, norm: Option<&RunningNorm>) -> Self {
        let Some(norm) = norm.filter(|n| n.count > 0.0) else {
            return Self {
                src: map.src.clone(),
                scale: map.sign.clone(),
                offset: vec![0.0; map.len()],
            };
        };
        // n = k·(x − μ) with k = gain / (σ + ε), so x = n / k + μ and
        // n'_i = k_i·(g_i·x[src_i] − μ_i) = g_i·(k_i / k_s)·n_s + k_i·(g_i·μ_s − μ_i).
        // A hidden feature (k = 0) carries nothing: its mirror image reads 0 too.
        let k = norm.scales();
        let mut scale = Vec::with_capacity(map.len());
        let mut offset = Vec::with_capacity(map.len());
        for (i, (&s, &g)) in map.src.iter().zip(&map.sign).enumerate() {
            let g = f64::from(g);
            if k[s] == 0.0 || k[i] == 0.0 {
                scale.push(0.0);
                offset.push(0.0);
                continue;
            }
            scale.push((g * k[i] / k[s]) as f32);
            offset.push((k[i] * (g * norm.mean[s] - norm.mean[i])) as f32);
        }
        Self {
            src: map.src.clone(),
            scale,
            offset,
        }
    }

    /// Mirrors every normalised row of `rows` into `out`.
    pub fn apply_rows(&self, rows: &[f32], out: &mut Vec<f32>) {
        out.resize(rows.len(), 0.0);
        let w = self.src.len();
        for (r, o) in rows.chunks_exact(w).zip(out.chunks_exact_mut(w)) {
            for (i, o) in o.iter_mut().enumerate() {
                *o = self.scale[i] * r[self.src[i]] + self.offset[i];
            }
        }
    }
}

/// What the fused update needs for the mirror loss of one update.
#[derive(Clone, Debug)]
pub struct SymmetryTerm {
    /// The observation map in normalised coordinates.
    pub obs: NormalizedMirror,
    /// The action map.
    pub action: SignedMap,
    /// The loss weight `c`.
    pub coef: f32,
}
