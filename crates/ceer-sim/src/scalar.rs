//! The scalar abstraction that lets one implementation of every algorithm run on `f64` (validation),
//! `f32` (single environments) and [`Lanes`] (W environments at once, one per SIMD lane).
//!
//! Batched physics puts environments, not bodies, across SIMD lanes: the tree walk is the same for
//! every environment, so a lane vector of W `f32` values behaves exactly like one scalar and the
//! algorithms need no SIMD-specific code. The GPU backend uses the same idea with one thread per
//! environment.

use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real number type the dynamics algorithms are generic over.
pub trait Real:
    Copy
    + Send
    + Sync
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + 'static
{
    /// The element type model parameters are stored in (`f32` for lanes).
    type Elem: Copy + Send + Sync + 'static;
    /// Broadcasts a model parameter.
    fn splat(e: Self::Elem) -> Self;
    /// Converts a constant.
    fn from_f64(x: f64) -> Self;
    /// Square root (lane-wise).
    fn sqrt(self) -> Self;
    /// Sine and cosine (lane-wise).
    fn sin_cos(self) -> (Self, Self);
    /// Lane-wise maximum.
    fn max(self, o: Self) -> Self;
    /// Lane-wise minimum.
    fn min(self, o: Self) -> Self;
    /// Lane-wise `if cond > 0 { a } else { b }`.
    fn select_pos(cond: Self, a: Self, b: Self) -> Self;
    /// Whether any lane is > 0.
    fn any_pos(self) -> bool;
    /// Lane-wise absolute value.
    fn abs(self) -> Self;
    /// The additive identity.
    #[inline(always)]
    fn zero() -> Self {
        Self::from_f64(0.0)
    }
    /// The multiplicative identity.
    #[inline(always)]
    fn one() -> Self {
        Self::from_f64(1.0)
    }
}

/// `Real` for a primitive float: everything but the conversion from `f64` and `sin_cos` is the
/// same for both widths.
macro_rules! impl_real_for_float {
    ($t:ty, $from_f64:expr, $sin_cos:expr) => {
        impl Real for $t {
            type Elem = $t;
            #[inline(always)]
            fn splat(e: $t) -> Self {
                e
            }
            #[inline(always)]
            fn from_f64(x: f64) -> Self {
                $from_f64(x)
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn sin_cos(self) -> (Self, Self) {
                $sin_cos(self)
            }
            #[inline(always)]
            fn max(self, o: Self) -> Self {
                if self > o { self } else { o }
            }
            #[inline(always)]
            fn min(self, o: Self) -> Self {
                if self < o { self } else { o }
            }
            #[inline(always)]
            fn select_pos(cond: Self, a: Self, b: Self) -> Self {
                if cond > 0.0 { a } else { b }
            }
            #[inline(always)]
            fn any_pos(self) -> bool {
                self > 0.0
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
        }
    };
}

impl_real_for_float!(f64, |x: f64| x, f64::sin_cos);
// f32 uses the vectorisable polynomial, so scalar and lane paths round identically.
impl_real_for_float!(f32, |x: f64| x as f32, sin_cos_f32);

/// Branch-free single-precision sine and cosine (Cephes' minimax polynomials after a three-part
/// Cody–Waite reduction by π/2): within 2 ulp of the correctly rounded value for |x| < 8192, and,
/// unlike libm, vectorisable across lanes. Both the scalar `f32` and the lane path use it, so the
/// batched simulator reproduces single-environment results bit for bit.
#[inline(always)]
pub fn sin_cos_f32(x: f32) -> (f32, f32) {
    let j = (x * std::f32::consts::FRAC_2_PI).round_ties_even();
    let r = ((x - j * 1.570_312_5) - j * 4.837_513e-4) - j * 7.549_79e-8;
    let r2 = r * r;
    let s = r + r * r2 * (-1.666_665_5e-1 + r2 * (8.332_161e-3 + r2 * -1.951_529_6e-4));
    let c =
        1.0 - 0.5 * r2 + r2 * r2 * (4.166_664_6e-2 + r2 * (-1.388_731_6e-3 + r2 * 2.443_315_7e-5));
    let quadrant = (j as i32) & 3;
    let (sv, cv) = if quadrant & 1 != 0 { (c, s) } else { (s, c) };
    let sin = if quadrant & 2 != 0 { -sv } else { sv };
    let cos = if (quadrant + 1) & 2 != 0 { -cv } else { cv };
    (sin, cos)
}

/// Number of environments per SIMD lane vector in the batched CPU path (8 × f32 = one AVX2 register).
pub const LANES: usize = 16;

/// W `f32` values, one per environment; every operation is lane-wise and auto-vectorised.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(32))]
pub struct Lanes<const W: usize>(pub [f32; W]);

impl<const W: usize> Lanes<W> {
    /// Loads W consecutive values.
    #[inline(always)]
    pub fn load(src: &[f32]) -> Self {
        let mut out = [0.0; W];
        out.copy_from_slice(&src[..W]);
        Self(out)
    }
    /// Stores W consecutive values.
    #[inline(always)]
    pub fn store(self, dst: &mut [f32]) {
        dst[..W].copy_from_slice(&self.0);
    }
}

macro_rules! lane_binop {
    ($trait:ident, $f:ident, $assign:ident, $fa:ident, $op:tt) => {
        impl<const W: usize> $trait for Lanes<W> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, rhs: Self) -> Self {
                let mut out = self.0;
                for i in 0..W {
                    out[i] = self.0[i] $op rhs.0[i];
                }
                Self(out)
            }
        }
        impl<const W: usize> $assign for Lanes<W> {
            #[inline(always)]
            fn $fa(&mut self, rhs: Self) {
                *self = *self $op rhs;
            }
        }
    };
}
lane_binop!(Add, add, AddAssign, add_assign, +);
lane_binop!(Sub, sub, SubAssign, sub_assign, -);
lane_binop!(Mul, mul, MulAssign, mul_assign, *);

impl<const W: usize> Div for Lanes<W> {
    type Output = Self;
    #[inline(always)]
    fn div(self, rhs: Self) -> Self {
        let mut out = self.0;
        for i in 0..W {
            out[i] = self.0[i] / rhs.0[i];
        }
        Self(out)
    }
}

impl<const W: usize> Neg for Lanes<W> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        let mut out = self.0;
        for v in out.iter_mut() {
            *v = -*v;
        }
        Self(out)
    }
}

impl<const W: usize> Real for Lanes<W> {
    type Elem = f32;
    #[inline(always)]
    fn splat(e: f32) -> Self {
        Self([e; W])
    }
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        Self([x as f32; W])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        let mut out = self.0;
        for v in out.iter_mut() {
            *v = v.sqrt();
        }
        Self(out)
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        let mut s = self.0;
        let mut c = self.0;
        for i in 0..W {
            (s[i], c[i]) = sin_cos_f32(self.0[i]);
        }
        (Self(s), Self(c))
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        Self(std::array::from_fn(|i| {
            if self.0[i] > o.0[i] {
                self.0[i]
            } else {
                o.0[i]
            }
        }))
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        Self(std::array::from_fn(|i| {
            if self.0[i] < o.0[i] {
                self.0[i]
            } else {
                o.0[i]
            }
        }))
    }
    #[inline(always)]
    fn select_pos(cond: Self, a: Self, b: Self) -> Self {
        Self(std::array::from_fn(|i| {
            if cond.0[i] > 0.0 { a.0[i] } else { b.0[i] }
        }))
    }
    #[inline(always)]
    fn any_pos(self) -> bool {
        self.0.iter().any(|v| *v > 0.0)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Self(self.0.map(f32::abs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_sin_cos_matches_f64_libm() {
        let mut worst = 0.0f64;
        for k in -200_000..=200_000 {
            let x = k as f32 * 1e-4 * std::f32::consts::PI; // ±20π
            let (s, c) = sin_cos_f32(x);
            let (s64, c64) = (x as f64).sin_cos();
            worst = worst
                .max((s as f64 - s64).abs())
                .max((c as f64 - c64).abs());
        }
        assert!(worst < 3e-7, "worst abs error {worst}");
    }
}
