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

impl Real for f64 {
    type Elem = f64;
    #[inline(always)]
    fn splat(e: f64) -> Self {
        e
    }
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        f64::sin_cos(self)
    }
}

impl Real for f32 {
    type Elem = f32;
    #[inline(always)]
    fn splat(e: f32) -> Self {
        e
    }
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        f32::sin_cos(self)
    }
}

/// Number of environments per SIMD lane vector in the batched CPU path (8 × f32 = one AVX2 register).
pub const LANES: usize = 8;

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
            (s[i], c[i]) = self.0[i].sin_cos();
        }
        (Self(s), Self(c))
    }
}
