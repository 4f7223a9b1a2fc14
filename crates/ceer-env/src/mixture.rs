//! The analytical compliance-space mixture of experts (paper III-E.1; spec §3): any per-axis
//! stiffness `K ∈ [100, 600]` N/m is reached by weighing the two neighbouring anchor experts
//! linearly in compliance `C = 1/K`, and composing their decoded hand offsets in metres, the
//! d-component from the d-axis experts (`axis_component`). The gate has no parameters.

use crate::compliance::{ComplianceError, STIFF_AXIS_N_PER_M};

/// Anchor stiffnesses (N/m), softest first; the 600 anchor is the iso600 expert on every axis.
pub const ANCHORS_N_PER_M: [f64; 4] = [100.0, 200.0, 400.0, STIFF_AXIS_N_PER_M];

/// The MoE output limit per axis (m): ±0.999 · 0.35.
pub const OUTPUT_LIMIT_M: f64 = 0.999 * 0.35;

/// Gate weights over [`ANCHORS_N_PER_M`] for stiffness `k`: clamped to [100, 600], then
/// `w_lo = (1/K − 1/k_hi) / (1/k_lo − 1/k_hi)`, `w_hi = 1 − w_lo` for the anchors
/// `k_lo < K ≤ k_hi`; all other weights 0. So `Σ w_i / k_i = 1/K` exactly (inside the range).
pub fn gate_weights(k_n_per_m: f64) -> Result<[f64; 4], ComplianceError> {
    if !(k_n_per_m.is_finite() && k_n_per_m > 0.0) {
        return Err(ComplianceError::BadStiffness(k_n_per_m));
    }
    let k = k_n_per_m.clamp(ANCHORS_N_PER_M[0], ANCHORS_N_PER_M[3]);
    let mut w = [0.0; 4];
    if k <= ANCHORS_N_PER_M[0] {
        w[0] = 1.0;
        return Ok(w);
    }
    let hi = ANCHORS_N_PER_M
        .iter()
        .position(|&a| k <= a)
        .expect("k is clamped to the last anchor");
    let (k_lo, k_hi) = (ANCHORS_N_PER_M[hi - 1], ANCHORS_N_PER_M[hi]);
    let w_lo = (1.0 / k - 1.0 / k_hi) / (1.0 / k_lo - 1.0 / k_hi);
    w[hi - 1] = w_lo;
    w[hi] = 1.0 - w_lo;
    Ok(w)
}

/// One policy step's decoded hand offsets of the ten experts (m, heading frame, `[hand][axis]`).
#[derive(Clone, Debug, PartialEq)]
pub struct ExpertOffsets {
    /// The iso600 expert.
    pub iso600: [[f64; 3]; 2],
    /// `directional[d][i]`: the expert whose soft axis is `d` at anchor `ANCHORS_N_PER_M[i]`
    /// (i = 0, 1, 2 for 100, 200, 400 N/m).
    pub directional: [[[[f64; 3]; 2]; 3]; 3],
}

/// The names of the experts in [`ExpertOffsets::directional`] order, `[axis][anchor]`.
pub const DIRECTIONAL_NAMES: [[&str; 3]; 3] = [
    ["x100", "x200", "x400"],
    ["y100", "y200", "y400"],
    ["z100", "z200", "z400"],
];

/// The composed hand offsets for per-hand, per-axis stiffness `k[hand][axis]`:
/// `Δx_{h,d} = w_{d,600} Δx^{iso600}_{h,d} + Σ_{i} w_{d,i} Δx^{(d,i)}_{h,d}`, clipped to
/// ±[`OUTPUT_LIMIT_M`]. Exact at the anchors (K = [200, 600, 600] takes x from x200 and y, z
/// from iso600).
pub fn compose_offsets(
    k_n_per_m: [[f64; 3]; 2],
    experts: &ExpertOffsets,
) -> Result<[[f64; 3]; 2], ComplianceError> {
    let mut out = [[0.0; 3]; 2];
    for h in 0..2 {
        for d in 0..3 {
            let w = gate_weights(k_n_per_m[h][d])?;
            let mut dx = w[3] * experts.iso600[h][d];
            for i in 0..3 {
                dx += w[i] * experts.directional[d][i][h][d];
            }
            out[h][d] = dx.clamp(-OUTPUT_LIMIT_M, OUTPUT_LIMIT_M);
        }
    }
    Ok(out)
}

/// The raw action that expert `e` (limits `s`) would have output for the composed offset:
/// `atanh(clip(Δx ⊘ s, ±0.999))` — its previous-action input in its own units (spec §3 [A]).
pub fn encode_for_expert(offset_m: [f64; 3], limit_m: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|d| (offset_m[d] / limit_m[d]).clamp(-0.999, 0.999).atanh())
}
