//! Forward-mode automatic differentiation: a value and its derivatives with respect to `N`
//! seeded variables, carried through the same arithmetic as the value.
//!
//! Code written once over [`Real`] runs on `f64` (the residual) and on [`Dual`] (the residual
//! and its exact gradient in one pass): the camera projection and the stripe residual are
//! written that way, so the Jacobian of `joint_refine` is not a second, hand-derived copy of
//! the model that could drift from it.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// The arithmetic a model needs: what `f64` and [`Dual`] both provide.
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// A constant (no derivative).
    fn c(v: f64) -> Self;
    /// The value, without derivatives.
    fn value(self) -> f64;
    fn sqrt(self) -> Self;
}

impl Real for f64 {
    #[inline]
    fn c(v: f64) -> Self {
        v
    }
    #[inline]
    fn value(self) -> f64 {
        self
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// A value `v` and its partial derivatives `d[i] = ∂v/∂z_i`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dual<const N: usize> {
    pub v: f64,
    pub d: [f64; N],
}

impl<const N: usize> Dual<N> {
    /// Variable `i` at value `v` (derivative 1 in slot `i`).
    pub fn var(v: f64, i: usize) -> Self {
        let mut d = [0.0; N];
        if let Some(s) = d.get_mut(i) {
            *s = 1.0;
        }
        Self { v, d }
    }
}

impl<const N: usize> Real for Dual<N> {
    #[inline]
    fn c(v: f64) -> Self {
        Self { v, d: [0.0; N] }
    }
    #[inline]
    fn value(self) -> f64 {
        self.v
    }
    #[inline]
    fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        let k = 0.5 / s;
        Self {
            v: s,
            d: self.d.map(|x| x * k),
        }
    }
}

impl<const N: usize> Add for Dual<N> {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        Self {
            v: self.v + o.v,
            d: std::array::from_fn(|i| self.d[i] + o.d[i]),
        }
    }
}

impl<const N: usize> Sub for Dual<N> {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        Self {
            v: self.v - o.v,
            d: std::array::from_fn(|i| self.d[i] - o.d[i]),
        }
    }
}

impl<const N: usize> Mul for Dual<N> {
    type Output = Self;
    #[inline]
    // The product rule: the derivative of a product is a sum.
    #[allow(clippy::suspicious_arithmetic_impl)]
    fn mul(self, o: Self) -> Self {
        Self {
            v: self.v * o.v,
            d: std::array::from_fn(|i| self.d[i] * o.v + self.v * o.d[i]),
        }
    }
}

impl<const N: usize> Div for Dual<N> {
    type Output = Self;
    #[inline]
    // The quotient rule.
    #[allow(clippy::suspicious_arithmetic_impl)]
    fn div(self, o: Self) -> Self {
        let inv = 1.0 / o.v;
        let v = self.v * inv;
        Self {
            v,
            d: std::array::from_fn(|i| (self.d[i] - v * o.d[i]) * inv),
        }
    }
}

impl<const N: usize> Neg for Dual<N> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self {
            v: -self.v,
            d: self.d.map(|x| -x),
        }
    }
}

/// Three-vectors over [`Real`], as arrays.
pub mod v3 {
    use super::Real;

    #[inline]
    pub fn dot<T: Real>(a: [T; 3], b: [T; 3]) -> T {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }
    #[inline]
    pub fn cross<T: Real>(a: [T; 3], b: [T; 3]) -> [T; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }
    #[inline]
    pub fn add<T: Real>(a: [T; 3], b: [T; 3]) -> [T; 3] {
        [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
    }
    #[inline]
    pub fn scale<T: Real>(a: [T; 3], s: T) -> [T; 3] {
        [a[0] * s, a[1] * s, a[2] * s]
    }
    #[inline]
    pub fn norm<T: Real>(a: [T; 3]) -> T {
        dot(a, a).sqrt()
    }
    #[inline]
    pub fn normalize<T: Real>(a: [T; 3]) -> [T; 3] {
        let n = norm(a);
        [a[0] / n, a[1] / n, a[2] / n]
    }
    /// A constant vector.
    #[inline]
    pub fn c<T: Real>(a: &nalgebra::Vector3<f64>) -> [T; 3] {
        [T::c(a.x), T::c(a.y), T::c(a.z)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// f(x, y) = sqrt(x·y + x/y) − y, and its gradient by hand.
    fn f<T: Real>(x: T, y: T) -> T {
        (x * y + x / y).sqrt() - y
    }

    #[test]
    fn gradient_matches_the_derivative_by_hand() {
        let (x, y) = (1.7, 0.6);
        let r = f(Dual::<2>::var(x, 0), Dual::<2>::var(y, 1));
        let s = (x * y + x / y).sqrt();
        let dx = (y + 1.0 / y) / (2.0 * s);
        let dy = (x - x / (y * y)) / (2.0 * s) - 1.0;
        // The same arithmetic in another order: equal to round-off (1e-15 relative).
        assert!((r.v - f(x, y)).abs() < 1e-15);
        assert!((r.d[0] - dx).abs() < 1e-14, "{} vs {dx}", r.d[0]);
        assert!((r.d[1] - dy).abs() < 1e-14, "{} vs {dy}", r.d[1]);
    }

    #[test]
    fn vector_helpers_differentiate_a_normalised_cross_product() {
        // ∂/∂t of normalize(a × b(t)), b(t) = b + t·e_x, against a central difference.
        let a = [0.3, -1.2, 0.8];
        let b = [1.1, 0.4, -0.5];
        let at = |t: f64| v3::normalize(v3::cross(a, [b[0] + t, b[1], b[2]]));
        let ad = a.map(Dual::<1>::c);
        let bd = [Dual::var(b[0], 0), Dual::c(b[1]), Dual::c(b[2])];
        let g = v3::normalize(v3::cross(ad, bd));
        let h = 1e-6;
        for k in 0..3 {
            let num = (at(h)[k] - at(-h)[k]) / (2.0 * h);
            // Central difference: O(h²) ≈ 1e-12 truncation, 1e-10 round-off.
            assert!(
                (g[k].d[0] - num).abs() < 1e-9,
                "{k}: {} vs {num}",
                g[k].d[0]
            );
        }
    }
}
