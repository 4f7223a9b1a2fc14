//! The protocol's trials: a force on one hand along a signed axis of the root (pelvis) frame, the
//! trials in batch order ([`eval_trials`]: `2 hands × 3 axes × 2 signs × |magnitudes|`, 60 for the
//! paper's `{5, 10, 15, 20, 30} N`), their magnitudes and timing settings, and the per-hand /
//! per-axis containers of the results.

use serde::{Deserialize, Serialize};

/// A hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Hand {
    /// Left hand.
    Left,
    /// Right hand.
    Right,
}

impl Hand {
    /// Both hands, left first.
    pub const ALL: [Hand; 2] = [Hand::Left, Hand::Right];

    /// The hand's end-effector frame in the G1 model.
    pub fn frame_name(self) -> &'static str {
        ceer_sim::g1::HAND_FRAMES[self as usize]
    }

    /// `"left"` or `"right"`.
    pub fn name(self) -> &'static str {
        ["left", "right"][self as usize]
    }
}

/// A Cartesian axis of the root frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// Forward.
    X,
    /// Left.
    Y,
    /// Up.
    Z,
}

impl Axis {
    /// x, y, z.
    pub const ALL: [Axis; 3] = [Axis::X, Axis::Y, Axis::Z];

    /// `"x"`, `"y"` or `"z"`.
    pub fn name(self) -> &'static str {
        ["x", "y", "z"][self as usize]
    }

    /// Unit vector along the axis.
    pub fn unit(self) -> [f64; 3] {
        std::array::from_fn(|c| if c == self as usize { 1.0 } else { 0.0 })
    }
}

/// Timing and magnitudes of the evaluation protocol (seconds, newtons).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalPerturbationConfig {
    /// Force magnitudes per axis and sign (N).
    pub magnitudes_n: Vec<f64>,
    /// Time without force before the ramp, for the controller to settle (s).
    pub settle_s: f64,
    /// Linear ramp from zero to the full force (s).
    pub ramp_s: f64,
    /// Hold at the full force (s).
    pub hold_s: f64,
    /// Measurement window: the last `measure_s` of the hold (s); also the pre-ramp window.
    pub measure_s: f64,
}

impl Default for EvalPerturbationConfig {
    fn default() -> Self {
        Self {
            magnitudes_n: vec![5.0, 10.0, 15.0, 20.0, 30.0],
            settle_s: 1.0,
            ramp_s: 0.5,
            hold_s: 2.0,
            measure_s: 0.5,
        }
    }
}

/// One trial: a force on one hand along a signed root-frame axis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalTrial {
    /// Pushed hand.
    pub hand: Hand,
    /// Root-frame axis.
    pub axis: Axis,
    /// +1 or −1.
    pub sign: f64,
    /// Force magnitude (N).
    pub magnitude_n: f64,
}

impl EvalTrial {
    /// Unit force direction in the root frame.
    pub fn dir_root(&self) -> [f64; 3] {
        self.axis.unit().map(|u| u * self.sign)
    }

    /// Full force in the root frame (N).
    pub fn force_root(&self) -> [f64; 3] {
        self.dir_root().map(|d| d * self.magnitude_n)
    }
}

/// The trials in batch order: hand, then axis, then sign (+ first), then magnitude.
pub fn eval_trials(magnitudes_n: &[f64]) -> Vec<EvalTrial> {
    let mut out = Vec::with_capacity(12 * magnitudes_n.len());
    for hand in Hand::ALL {
        for axis in Axis::ALL {
            for sign in [1.0, -1.0] {
                for &magnitude_n in magnitudes_n {
                    out.push(EvalTrial {
                        hand,
                        axis,
                        sign,
                        magnitude_n,
                    });
                }
            }
        }
    }
    out
}

/// A value per hand.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Hands<T> {
    /// Left hand.
    pub left: T,
    /// Right hand.
    pub right: T,
}

impl<T> Hands<T> {
    /// Builds both from a function of the hand.
    pub fn from_fn(mut f: impl FnMut(Hand) -> T) -> Self {
        Self {
            left: f(Hand::Left),
            right: f(Hand::Right),
        }
    }

    /// The value of `hand`.
    pub fn get(&self, hand: Hand) -> &T {
        match hand {
            Hand::Left => &self.left,
            Hand::Right => &self.right,
        }
    }
}

/// A value per root-frame axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Axes<T> {
    /// x (forward).
    pub x: T,
    /// y (left).
    pub y: T,
    /// z (up).
    pub z: T,
}

impl<T> Axes<T> {
    /// Builds all three from a function of the axis.
    pub fn from_fn(mut f: impl FnMut(Axis) -> T) -> Self {
        Self {
            x: f(Axis::X),
            y: f(Axis::Y),
            z: f(Axis::Z),
        }
    }

    /// The value of `axis`.
    pub fn get(&self, axis: Axis) -> &T {
        match axis {
            Axis::X => &self.x,
            Axis::Y => &self.y,
            Axis::Z => &self.z,
        }
    }
}
