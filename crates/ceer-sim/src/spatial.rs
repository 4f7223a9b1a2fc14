//! Minimal 3-D and spatial (6-D) algebra generic over [`Real`], in Featherstone's body-frame form.
//!
//! Conventions: a [`Xform`] `(rot, pos)` maps child coordinates to parent coordinates,
//! `x_parent = rot · x_child + pos`. Motion vectors are `(ang, lin)` = (ω, velocity of the frame's
//! origin); force vectors are `(ang, lin)` = (moment about the origin, force).

use crate::scalar::Real;

/// A 3-vector.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct V3<S> {
    /// x component.
    pub x: S,
    /// y component.
    pub y: S,
    /// z component.
    pub z: S,
}

impl<S: Real> V3<S> {
    /// Builds a vector.
    #[inline(always)]
    pub fn new(x: S, y: S, z: S) -> Self {
        Self { x, y, z }
    }
    /// The zero vector.
    #[inline(always)]
    pub fn zero() -> Self {
        Self::new(S::zero(), S::zero(), S::zero())
    }
    /// Broadcasts a parameter vector.
    #[inline(always)]
    pub fn splat(v: [S::Elem; 3]) -> Self {
        Self::new(S::splat(v[0]), S::splat(v[1]), S::splat(v[2]))
    }
    /// Sum.
    #[inline(always)]
    pub fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
    /// Difference.
    #[inline(always)]
    pub fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
    /// Scaling.
    #[inline(always)]
    pub fn scale(self, s: S) -> Self {
        Self::new(self.x * s, self.y * s, self.z * s)
    }
    /// Negation.
    #[inline(always)]
    pub fn neg(self) -> Self {
        Self::new(-self.x, -self.y, -self.z)
    }
    /// Dot product.
    #[inline(always)]
    pub fn dot(self, o: Self) -> S {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    /// Cross product.
    #[inline(always)]
    pub fn cross(self, o: Self) -> Self {
        Self::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }
}

/// A 3×3 matrix, rows `r[0..3]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct M3<S> {
    /// Rows.
    pub r: [V3<S>; 3],
}

impl<S: Real> M3<S> {
    /// The identity.
    #[inline(always)]
    pub fn identity() -> Self {
        let (o, z) = (S::one(), S::zero());
        Self {
            r: [V3::new(o, z, z), V3::new(z, o, z), V3::new(z, z, o)],
        }
    }
    /// Broadcasts a parameter matrix given row-major.
    #[inline(always)]
    pub fn splat(m: [[S::Elem; 3]; 3]) -> Self {
        Self {
            r: [V3::splat(m[0]), V3::splat(m[1]), V3::splat(m[2])],
        }
    }
    /// `self · v`.
    #[inline(always)]
    pub fn mul_vec(&self, v: V3<S>) -> V3<S> {
        V3::new(self.r[0].dot(v), self.r[1].dot(v), self.r[2].dot(v))
    }
    /// `selfᵀ · v`.
    #[inline(always)]
    pub fn tmul_vec(&self, v: V3<S>) -> V3<S> {
        self.r[0]
            .scale(v.x)
            .add(self.r[1].scale(v.y))
            .add(self.r[2].scale(v.z))
    }
    /// Column `j`.
    #[inline(always)]
    pub fn col(&self, j: usize) -> V3<S> {
        let pick = |v: &V3<S>| match j {
            0 => v.x,
            1 => v.y,
            _ => v.z,
        };
        V3::new(pick(&self.r[0]), pick(&self.r[1]), pick(&self.r[2]))
    }
    /// `self · o`.
    #[inline(always)]
    pub fn mul_mat(&self, o: &Self) -> Self {
        Self {
            r: [
                o.tmul_vec(self.r[0]),
                o.tmul_vec(self.r[1]),
                o.tmul_vec(self.r[2]),
            ],
        }
    }
    /// Transpose.
    #[inline(always)]
    pub fn transpose(&self) -> Self {
        Self {
            r: [self.col(0), self.col(1), self.col(2)],
        }
    }
    /// Rotation by `angle` about the unit `axis` (Rodrigues), given sin and cos of the angle.
    #[inline(always)]
    pub fn axis_angle(axis: V3<S>, s: S, c: S) -> Self {
        let t = S::one() - c;
        let (x, y, z) = (axis.x, axis.y, axis.z);
        Self {
            r: [
                V3::new(t * x * x + c, t * x * y - s * z, t * x * z + s * y),
                V3::new(t * x * y + s * z, t * y * y + c, t * y * z - s * x),
                V3::new(t * x * z - s * y, t * y * z + s * x, t * z * z + c),
            ],
        }
    }
    /// Rotation matrix of a unit quaternion (w, x, y, z).
    #[inline(always)]
    pub fn from_quat(w: S, x: S, y: S, z: S) -> Self {
        let two = S::from_f64(2.0);
        let o = S::one();
        Self {
            r: [
                V3::new(
                    o - two * (y * y + z * z),
                    two * (x * y - w * z),
                    two * (x * z + w * y),
                ),
                V3::new(
                    two * (x * y + w * z),
                    o - two * (x * x + z * z),
                    two * (y * z - w * x),
                ),
                V3::new(
                    two * (x * z - w * y),
                    two * (y * z + w * x),
                    o - two * (x * x + y * y),
                ),
            ],
        }
    }
}

/// A symmetric 3×3 matrix (xx, yy, zz, xy, xz, yz).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sym3<S> {
    /// Entries xx, yy, zz, xy, xz, yz.
    pub e: [S; 6],
}

impl<S: Real> Sym3<S> {
    /// The zero matrix.
    #[inline(always)]
    pub fn zero() -> Self {
        Self { e: [S::zero(); 6] }
    }
    /// `self · v`.
    #[inline(always)]
    pub fn mul_vec(&self, v: V3<S>) -> V3<S> {
        let [xx, yy, zz, xy, xz, yz] = self.e;
        V3::new(
            xx * v.x + xy * v.y + xz * v.z,
            xy * v.x + yy * v.y + yz * v.z,
            xz * v.x + yz * v.y + zz * v.z,
        )
    }
    /// Entry-wise sum.
    #[inline(always)]
    pub fn add(&self, o: &Self) -> Self {
        let mut e = self.e;
        for (a, b) in e.iter_mut().zip(o.e) {
            *a += b;
        }
        Self { e }
    }
    /// `rot · self · rotᵀ`.
    #[inline(always)]
    pub fn rotate(&self, rot: &M3<S>) -> Self {
        // A = rot · self (full), then (A · rotᵀ) symmetric entries.
        let a0 = self.mul_vec(rot.r[0]);
        let a1 = self.mul_vec(rot.r[1]);
        let a2 = self.mul_vec(rot.r[2]);
        // Row i of rot·S equals (S·rot_i)ᵀ because S is symmetric; entry (i,j) = rot_j · (S rot_i).
        Self {
            e: [
                rot.r[0].dot(a0),
                rot.r[1].dot(a1),
                rot.r[2].dot(a2),
                rot.r[1].dot(a0),
                rot.r[2].dot(a0),
                rot.r[2].dot(a1),
            ],
        }
    }
    /// `-[a]×[b]× - [b]×[a]×` for the parallel-axis terms (symmetric).
    #[inline(always)]
    pub fn cross_sym(a: V3<S>, b: V3<S>) -> Self {
        // -[a]x[b]x = (a·b) I - b aᵀ ; the symmetric sum is 2(a·b)I - (b aᵀ + a bᵀ).
        let d = a.dot(b);
        let two = S::from_f64(2.0);
        Self {
            e: [
                two * (d - a.x * b.x),
                two * (d - a.y * b.y),
                two * (d - a.z * b.z),
                -(a.x * b.y + a.y * b.x),
                -(a.x * b.z + a.z * b.x),
                -(a.y * b.z + a.z * b.y),
            ],
        }
    }
}

/// A rigid transform from child to parent coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Xform<S> {
    /// Rotation (child axes in parent coordinates).
    pub rot: M3<S>,
    /// Child origin in parent coordinates.
    pub pos: V3<S>,
}

impl<S: Real> Xform<S> {
    /// The identity transform.
    #[inline(always)]
    pub fn identity() -> Self {
        Self {
            rot: M3::identity(),
            pos: V3::zero(),
        }
    }
    /// `self ∘ o` (apply `o` first).
    #[inline(always)]
    pub fn compose(&self, o: &Self) -> Self {
        Self {
            rot: self.rot.mul_mat(&o.rot),
            pos: self.pos.add(self.rot.mul_vec(o.pos)),
        }
    }
    /// Maps a point from child to parent coordinates.
    #[inline(always)]
    pub fn apply_point(&self, p: V3<S>) -> V3<S> {
        self.pos.add(self.rot.mul_vec(p))
    }
    /// Maps a point from parent to child coordinates.
    #[inline(always)]
    pub fn inv_apply_point(&self, p: V3<S>) -> V3<S> {
        self.rot.tmul_vec(p.sub(self.pos))
    }
    /// Motion vector, parent coordinates → child coordinates.
    #[inline(always)]
    pub fn motion_to_child(&self, m: Sv<S>) -> Sv<S> {
        Sv {
            ang: self.rot.tmul_vec(m.ang),
            lin: self.rot.tmul_vec(m.lin.add(m.ang.cross(self.pos))),
        }
    }
    /// Force vector, parent coordinates → child coordinates.
    #[inline(always)]
    pub fn force_to_child(&self, f: Sv<S>) -> Sv<S> {
        Sv {
            ang: self.rot.tmul_vec(f.ang.sub(self.pos.cross(f.lin))),
            lin: self.rot.tmul_vec(f.lin),
        }
    }
    /// The inverse transform (parent → child).
    #[inline(always)]
    pub fn inverse(&self) -> Self {
        let rot = self.rot.transpose();
        Self {
            pos: rot.mul_vec(self.pos).neg(),
            rot,
        }
    }
    /// Force vector, child coordinates → parent coordinates.
    #[inline(always)]
    pub fn force_to_parent(&self, f: Sv<S>) -> Sv<S> {
        let lin = self.rot.mul_vec(f.lin);
        Sv {
            ang: self.rot.mul_vec(f.ang).add(self.pos.cross(lin)),
            lin,
        }
    }
}

/// A spatial vector (motion or force), `(ang, lin)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sv<S> {
    /// Angular part (ω, or moment about the origin).
    pub ang: V3<S>,
    /// Linear part (origin velocity, or force).
    pub lin: V3<S>,
}

impl<S: Real> Sv<S> {
    /// The zero vector.
    #[inline(always)]
    pub fn zero() -> Self {
        Self {
            ang: V3::zero(),
            lin: V3::zero(),
        }
    }
    /// Sum.
    #[inline(always)]
    pub fn add(self, o: Self) -> Self {
        Self {
            ang: self.ang.add(o.ang),
            lin: self.lin.add(o.lin),
        }
    }
    /// Difference.
    #[inline(always)]
    pub fn sub(self, o: Self) -> Self {
        Self {
            ang: self.ang.sub(o.ang),
            lin: self.lin.sub(o.lin),
        }
    }
    /// Scaling.
    #[inline(always)]
    pub fn scale(self, s: S) -> Self {
        Self {
            ang: self.ang.scale(s),
            lin: self.lin.scale(s),
        }
    }
    /// The pairing of a motion (`self`) with a force: power.
    #[inline(always)]
    pub fn dot(self, f: Self) -> S {
        self.ang.dot(f.ang) + self.lin.dot(f.lin)
    }
    /// Motion cross motion, `self ×ₘ m`.
    #[inline(always)]
    pub fn cross_motion(self, m: Self) -> Self {
        Self {
            ang: self.ang.cross(m.ang),
            lin: self.ang.cross(m.lin).add(self.lin.cross(m.ang)),
        }
    }
    /// Motion cross force, `self ×* f`.
    #[inline(always)]
    pub fn cross_force(self, f: Self) -> Self {
        Self {
            ang: self.ang.cross(f.ang).add(self.lin.cross(f.lin)),
            lin: self.ang.cross(f.lin),
        }
    }
}

/// A spatial inertia about a frame's origin: mass, first moment `h = m·c`, rotational inertia about the
/// origin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertia<S> {
    /// Mass (kg).
    pub mass: S,
    /// First moment of mass `m·c` (kg·m).
    pub h: V3<S>,
    /// Rotational inertia about the frame origin (kg·m²).
    pub rot: Sym3<S>,
}

impl<S: Real> Inertia<S> {
    /// The zero inertia.
    #[inline(always)]
    pub fn zero() -> Self {
        Self {
            mass: S::zero(),
            h: V3::zero(),
            rot: Sym3::zero(),
        }
    }
    /// `I · v` (momentum of a motion), as a force vector.
    #[inline(always)]
    pub fn mul_motion(&self, v: Sv<S>) -> Sv<S> {
        Sv {
            ang: self.rot.mul_vec(v.ang).add(self.h.cross(v.lin)),
            lin: v.lin.scale(self.mass).sub(self.h.cross(v.ang)),
        }
    }
    /// Entry-wise sum.
    #[inline(always)]
    pub fn add(&self, o: &Self) -> Self {
        Self {
            mass: self.mass + o.mass,
            h: self.h.add(o.h),
            rot: self.rot.add(&o.rot),
        }
    }
    /// This inertia (given in child coordinates) expressed in the parent frame of `x`.
    #[inline(always)]
    pub fn to_parent(&self, x: &Xform<S>) -> Self {
        let h_rot = x.rot.mul_vec(self.h);
        let p = x.pos;
        let rot = self
            .rot
            .rotate(&x.rot)
            .add(&Sym3::cross_sym(h_rot, p))
            .add(&Sym3::cross_sym(p, p).half_scaled(self.mass));
        Self {
            mass: self.mass,
            h: h_rot.add(p.scale(self.mass)),
            rot,
        }
    }
}

impl<S: Real> Sym3<S> {
    /// `self · s / 2` (used because `cross_sym(p, p)` counts the square twice).
    #[inline(always)]
    pub fn half_scaled(&self, s: S) -> Self {
        let k = s * S::from_f64(0.5);
        let mut e = self.e;
        for v in e.iter_mut() {
            *v *= k;
        }
        Self { e }
    }
}
