//! End-effector compliance for Stage 2: the named experts, the compliance target
//! `x* = x_nom + F/K` and the reward terms that train a residual policy towards it
//! (`shared/design/stage2-spec.md` §1; paper III-A, III-D).
//!
//! All vectors are per axis in the heading frame (m, N, N/m); hands are `[left, right]`.
//! These are pure functions so that training, evaluation and the tests share one definition.

/// Errors naming a bad expert or stiffness.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ComplianceError {
    /// An expert name that is not one of [`EE_EXPERT_NAMES`].
    #[error("unknown EE expert '{0}'; expected one of {names}", names = EE_EXPERT_NAMES.join(", "))]
    UnknownExpert(String),
    /// A stiffness outside (0, ∞) or not finite.
    #[error("stiffness {0} N/m must be finite and > 0")]
    BadStiffness(f64),
}

/// The ten EE experts of the mixture and the fixed-200 baseline.
pub const EE_EXPERT_NAMES: [&str; 11] = [
    "iso600", "x100", "x200", "x400", "y100", "y200", "y400", "z100", "z200", "z400", "fixed200",
];

/// Stiffness of the stiff axes of every directional expert (N/m).
pub const STIFF_AXIS_N_PER_M: f64 = 600.0;

/// One EE expert: its target stiffness and its limits (spec table 1.2).
#[derive(Clone, Debug, PartialEq)]
pub struct ExpertSpec {
    /// Name (`iso600`, `x100`, …, `fixed200`).
    pub name: String,
    /// Target stiffness per axis, the same for both hands (N/m).
    pub stiffness_n_per_m: [f64; 3],
    /// Residual limit `s` per axis: `Δx = tanh(a) ⊙ s` (m).
    pub residual_limit_m: [f64; 3],
    /// Clamp of the target offset `F/K` per axis (m).
    pub max_offset_m: [f64; 3],
    /// Force-limit penalty threshold per axis (N).
    pub force_limit_n: [f64; 3],
    /// The soft axis of a directional expert (0 = x, 1 = y, 2 = z).
    pub soft_axis: Option<usize>,
}

impl ExpertSpec {
    /// The expert called `name`.
    pub fn named(name: &str) -> Result<Self, ComplianceError> {
        let spec = |k: [f64; 3], s: [f64; 3], m: [f64; 3], f: [f64; 3], soft| Self {
            name: name.to_string(),
            stiffness_n_per_m: k,
            residual_limit_m: s,
            max_offset_m: m,
            force_limit_n: f,
            soft_axis: soft,
        };
        match name {
            "iso600" => Ok(spec([600.0; 3], [0.15; 3], [0.25; 3], [15.0; 3], None)),
            "fixed200" => Ok(spec([200.0; 3], [0.15; 3], [0.25; 3], [15.0; 3], None)),
            _ => {
                let mut chars = name.chars();
                let axis = match chars.next() {
                    Some('x') => 0,
                    Some('y') => 1,
                    Some('z') => 2,
                    _ => return Err(ComplianceError::UnknownExpert(name.into())),
                };
                let soft_k: f64 = match chars.as_str() {
                    "100" => 100.0,
                    "200" => 200.0,
                    "400" => 400.0,
                    _ => return Err(ComplianceError::UnknownExpert(name.into())),
                };
                let mut k = [STIFF_AXIS_N_PER_M; 3];
                let mut s = [0.15; 3];
                let mut m = [0.05; 3];
                let mut f = [30.0; 3];
                k[axis] = soft_k;
                // 30 N / 100 N/m = 0.30 m plus a 0.05 m margin on the softest axis.
                s[axis] = if soft_k == 100.0 { 0.35 } else { 0.15 };
                m[axis] = if soft_k == 100.0 { 0.35 } else { 0.25 };
                f[axis] = 15.0;
                Ok(spec(k, s, m, f, Some(axis)))
            }
        }
    }
}

/// Decodes a raw residual action into a hand offset: `tanh(clamp(a, ±10)) ⊙ s` (m).
pub fn decode_offset(action: [f64; 3], limit_m: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|d| action[d].clamp(-10.0, 10.0).tanh() * limit_m[d])
}

/// The compliance target `x* = x_nom + clamp(F/K, ±max_offset)` per axis.
pub fn compliance_target(
    x_nom: [f64; 3],
    force_n: [f64; 3],
    stiffness_n_per_m: [f64; 3],
    max_offset_m: [f64; 3],
) -> [f64; 3] {
    std::array::from_fn(|d| {
        let m = max_offset_m[d];
        x_nom[d] + (force_n[d] / stiffness_n_per_m[d]).clamp(-m, m)
    })
}

/// `e = ½ Σ_h ‖x_h − x*_h‖` (m, not squared): the EE tracking error of Eq. (1).
pub fn ee_tracking_error(x: [[f64; 3]; 2], x_star: [[f64; 3]; 2]) -> f64 {
    0.5 * (0..2)
        .map(|h| {
            (0..3)
                .map(|d| (x[h][d] - x_star[h][d]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum::<f64>()
}

/// The tracking reward `exp(−e / σ)`.
pub fn tracking_reward(error_m: f64, sigma_m: f64) -> f64 {
    (-error_m / sigma_m).exp()
}

/// The force-limit penalty (≤ 0): the force the commanded offset does not relieve,
/// `rem = max(0, |F| − max(0, K ⊙ Δcmd ⊙ sign F))`, beyond the limit, relative to it,
/// averaged over hands and axes: `−mean max(0, rem − F_lim) / F_lim`.
pub fn force_limit_penalty(
    offset_cmd_m: [[f64; 3]; 2],
    force_n: [[f64; 3]; 2],
    stiffness_n_per_m: [f64; 3],
    force_limit_n: [f64; 3],
) -> f64 {
    let mut sum = 0.0;
    for h in 0..2 {
        for d in 0..3 {
            let f = force_n[h][d];
            let relief = (stiffness_n_per_m[d] * offset_cmd_m[h][d] * f.signum()).max(0.0);
            let rem = (f.abs() - relief).max(0.0);
            sum += (rem - force_limit_n[d]).max(0.0) / force_limit_n[d];
        }
    }
    -sum / 6.0
}

/// The residual smoothness penalty (≤ 0) on raw actions:
/// `−(w₀‖a_t‖² + w₁‖a_t − a_{t−1}‖² + w₂‖a_t − 2a_{t−1} + a_{t−2}‖²)`.
pub fn residual_smoothness(a: &[f64], a1: &[f64], a2: &[f64], weights: [f64; 3]) -> f64 {
    let mut terms = [0.0; 3];
    for i in 0..a.len() {
        terms[0] += a[i] * a[i];
        terms[1] += (a[i] - a1[i]).powi(2);
        terms[2] += (a[i] - 2.0 * a1[i] + a2[i]).powi(2);
    }
    -(weights[0] * terms[0] + weights[1] * terms[1] + weights[2] * terms[2])
}

/// The largest force magnitude along unit direction `dir` that keeps `x_nom + F/K` inside the
/// box `[lo, hi]` shrunk by `scale` about its centre (margin-aware sampling, spec §1.6): per
/// axis `(hi − x_nom)·K/d` for `d > 0` and `(x_nom − lo)·K/(−d)` for `d < 0`. Infinite when no
/// axis limits it; 0 when `x_nom` is already outside.
pub fn margin_force_cap(
    x_nom: [f64; 3],
    dir: [f64; 3],
    stiffness_n_per_m: [f64; 3],
    lo: [f64; 3],
    hi: [f64; 3],
    scale: f64,
) -> f64 {
    let mut cap = f64::INFINITY;
    for d in 0..3 {
        let c = 0.5 * (lo[d] + hi[d]);
        let half = 0.5 * (hi[d] - lo[d]) * scale;
        let (l, h) = (c - half, c + half);
        let room = if dir[d] > 1e-12 {
            (h - x_nom[d]) * stiffness_n_per_m[d] / dir[d]
        } else if dir[d] < -1e-12 {
            (x_nom[d] - l) * stiffness_n_per_m[d] / -dir[d]
        } else {
            f64::INFINITY
        };
        cap = cap.min(room.max(0.0));
    }
    cap
}
