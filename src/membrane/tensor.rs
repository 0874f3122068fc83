//! Small fixed-size tensors for the per-face membrane mechanics, generic over the scalar.
//!
//! * [`Sym2`]: a symmetric 2×2 tensor in a face's reference frame (the right Cauchy–Green
//!   tensor C, the second Piola–Kirchhoff stress S, the Maxwell stress S_M).
//! * [`Mat32`]: a 3×2 matrix `m[α][k]` (row α = lab-frame component x, y, z; column k = reference
//!   direction of the face's own 2D frame): the deformation gradient F and the first
//!   Piola–Kirchhoff stress P = F·S.
//!
//! The scalar is any [`Real`]: `f64` for one face, [`Lanes`] (`LANES` faces side by side, f64)
//! so that the force loop vectorises, or [`Lanes32`] (`LANES32` faces in f32, the same 64 bytes
//! per value: the optional single-precision force pass, `[capsule] force_precision = "f32"`).
//! Every [`Lanes`] operation is the `f64` operation applied lane by lane (IEEE add, sub, mul,
//! div and sqrt are correctly rounded, and Rust never fuses them into FMAs), so a face gives
//! bitwise the same result whichever f64 path computes it.

use serde::{Deserialize, Serialize};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Number of faces processed side by side by [`Lanes`].
pub const LANES: usize = 8;

/// The scalar of the per-face mathematics.
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Send
    + Sync
{
    /// The constant `v` (in every lane).
    fn splat(v: f64) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// Number of faces processed side by side by [`Lanes32`]: 16 f32 fill the 64 bytes of 8 f64, so
/// the f32 pass does twice the faces per instruction in the same registers.
pub const LANES32: usize = 16;

/// A lane vector of faces side by side: `$n` values of `$f`, operated on element-wise, with
/// [`Real`] (constants given in f64 are rounded to `$f` once).
macro_rules! lanes_type {
    ($(#[$doc:meta])* $name:ident, $f:ty, $n:expr) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, PartialEq)]
        #[repr(C, align(64))]
        pub struct $name(pub [$f; $n]);

        impl Add for $name {
            type Output = $name;
            #[inline(always)]
            fn add(self, o: $name) -> $name {
                $name(std::array::from_fn(|l| self.0[l] + o.0[l]))
            }
        }
        impl Sub for $name {
            type Output = $name;
            #[inline(always)]
            fn sub(self, o: $name) -> $name {
                $name(std::array::from_fn(|l| self.0[l] - o.0[l]))
            }
        }
        impl Mul for $name {
            type Output = $name;
            #[inline(always)]
            fn mul(self, o: $name) -> $name {
                $name(std::array::from_fn(|l| self.0[l] * o.0[l]))
            }
        }
        impl Div for $name {
            type Output = $name;
            #[inline(always)]
            fn div(self, o: $name) -> $name {
                $name(std::array::from_fn(|l| self.0[l] / o.0[l]))
            }
        }
        impl Neg for $name {
            type Output = $name;
            #[inline(always)]
            fn neg(self) -> $name {
                $name(self.0.map(|v| -v))
            }
        }
        impl Real for $name {
            #[inline(always)]
            fn splat(v: f64) -> Self {
                $name([v as $f; $n])
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                $name(self.0.map(<$f>::sqrt))
            }
        }
        impl $name {
            /// Lanes from a function of the lane index.
            #[inline(always)]
            pub fn from_fn(f: impl FnMut(usize) -> $f) -> Self {
                $name(std::array::from_fn(f))
            }
        }
    };
}

/// The 8×8 transpose of lane vectors: `out[l].0[q] = rows[q].0[l]`, so that the values of
/// one face (lane `l`) become one vector, for scattering a face's nodal terms into a
/// per-node record with one vector add. With AVX-512 three rounds of register shuffles, with
/// AVX (256-bit) two rounds per 4×4 block (`transpose8_avx`); otherwise element by element
/// (the same values either way: a transpose only moves them).
#[inline(always)]
pub fn transpose8(rows: &[Lanes; 8]) -> [Lanes; 8] {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
    {
        use std::arch::x86_64::*;
        // SAFETY: the target has AVX-512F (checked at compile time), and `Lanes` is 64 bytes
        // aligned to 64, the layout of __m512d.
        unsafe {
            let r: [__m512d; 8] = std::array::from_fn(|q| _mm512_load_pd(rows[q].0.as_ptr()));
            // pairs of rows interleaved: t[2p] = (r[2p][0], r[2p+1][0], r[2p][2], r[2p+1][2], ...)
            let t: [__m512d; 8] = std::array::from_fn(|i| {
                let (a, b) = (r[i & !1], r[i | 1]);
                if i & 1 == 0 {
                    _mm512_unpacklo_pd(a, b)
                } else {
                    _mm512_unpackhi_pd(a, b)
                }
            });
            // 128-bit pairs of rows 4p..4p+3
            let lo = _mm512_set_epi64(13, 12, 5, 4, 9, 8, 1, 0);
            let hi = _mm512_set_epi64(15, 14, 7, 6, 11, 10, 3, 2);
            let u: [__m512d; 8] = std::array::from_fn(|i| {
                let base = (i & 4) | (i & 1);
                let (a, b) = (t[base], t[base + 2]);
                if i & 2 == 0 {
                    _mm512_permutex2var_pd(a, lo, b)
                } else {
                    _mm512_permutex2var_pd(a, hi, b)
                }
            });
            let mut out = [Lanes::splat(0.0); 8];
            for (l, o) in out.iter_mut().enumerate() {
                let (a, b) = (u[l & 3], u[(l & 3) + 4]);
                let v = if l < 4 {
                    _mm512_shuffle_f64x2(a, b, 0x44)
                } else {
                    _mm512_shuffle_f64x2(a, b, 0xEE)
                };
                _mm512_store_pd(o.0.as_mut_ptr(), v);
            }
            out
        }
    }
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx",
        not(target_feature = "avx512f")
    ))]
    {
        transpose8_avx(rows)
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        any(target_feature = "avx512f", target_feature = "avx")
    )))]
    {
        transpose8_by_element(rows)
    }
}

/// [`transpose8`] with 256-bit registers (AVX, no AVX-512): four 4×4 block transposes, each
/// two rounds of shuffles (pairs interleaved, then 128-bit halves exchanged). Output row `l`
/// takes its low half from the block of input rows 0..4 and its high half from rows 4..8.
#[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
#[inline(always)]
#[cfg_attr(target_feature = "avx512f", allow(dead_code))]
fn transpose8_avx(rows: &[Lanes; 8]) -> [Lanes; 8] {
    use std::arch::x86_64::*;
    // SAFETY: the target has AVX (checked at compile time); `Lanes` is 64 bytes aligned to
    // 64, so both of its 32-byte halves are aligned for __m256d loads and stores.
    unsafe {
        // a[h][q]: half h (elements 4h..4h+4) of input row q
        let a: [[__m256d; 8]; 2] = std::array::from_fn(|h| {
            std::array::from_fn(|q| _mm256_load_pd(rows[q].0.as_ptr().add(4 * h)))
        });
        // the 4×4 block of input rows 4g..4g+4 and columns 4h..4h+4, transposed: o[l] holds
        // column 4h + l of those rows
        let block = |h: usize, g: usize| -> [__m256d; 4] {
            let r = &a[h][4 * g..4 * g + 4];
            let t0 = _mm256_unpacklo_pd(r[0], r[1]);
            let t1 = _mm256_unpackhi_pd(r[0], r[1]);
            let t2 = _mm256_unpacklo_pd(r[2], r[3]);
            let t3 = _mm256_unpackhi_pd(r[2], r[3]);
            [
                _mm256_permute2f128_pd(t0, t2, 0x20),
                _mm256_permute2f128_pd(t1, t3, 0x20),
                _mm256_permute2f128_pd(t0, t2, 0x31),
                _mm256_permute2f128_pd(t1, t3, 0x31),
            ]
        };
        let mut out = [Lanes::splat(0.0); 8];
        for h in 0..2 {
            let (lo, hi) = (block(h, 0), block(h, 1));
            for l in 0..4 {
                let o = out[4 * h + l].0.as_mut_ptr();
                _mm256_store_pd(o, lo[l]);
                _mm256_store_pd(o.add(4), hi[l]);
            }
        }
        out
    }
}

/// [`transpose8`] element by element (the path of targets without AVX-512).
#[inline(always)]
#[cfg_attr(
    all(
        target_arch = "x86_64",
        any(target_feature = "avx512f", target_feature = "avx")
    ),
    allow(dead_code)
)]
fn transpose8_by_element(rows: &[Lanes; 8]) -> [Lanes; 8] {
    std::array::from_fn(|l| Lanes::from_fn(|q| rows[q].0[l]))
}

lanes_type!(
    /// `LANES` values of `f64`, one per face, operated on element-wise.
    Lanes,
    f64,
    LANES
);
lanes_type!(
    /// `LANES32` values of `f32`, one per face, operated on element-wise (the single-precision
    /// force pass).
    Lanes32,
    f32,
    LANES32
);

/// 3×2 matrix, `m[α][k]`: α ∈ {x, y, z} lab component, k ∈ {0, 1} reference direction.
pub type Mat32<T = f64> = [[T; 2]; 3];

/// Symmetric 2×2 tensor `[[xx, xy], [xy, yy]]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Sym2<T = f64> {
    /// Component (0, 0).
    pub xx: T,
    /// Components (0, 1) = (1, 0).
    pub xy: T,
    /// Component (1, 1).
    pub yy: T,
}

impl Sym2 {
    /// The zero tensor.
    pub const ZERO: Sym2 = Sym2 {
        xx: 0.0,
        xy: 0.0,
        yy: 0.0,
    };
    /// The identity.
    pub const IDENTITY: Sym2 = Sym2 {
        xx: 1.0,
        xy: 0.0,
        yy: 1.0,
    };
    /// Largest absolute component.
    pub fn max_abs(self) -> f64 {
        self.xx.abs().max(self.xy.abs()).max(self.yy.abs())
    }
    /// `[xx, xy, yy]`.
    #[inline]
    pub fn to_array(self) -> [f64; 3] {
        [self.xx, self.xy, self.yy]
    }
    /// From `[xx, xy, yy]`.
    #[inline]
    pub fn from_array(a: [f64; 3]) -> Self {
        Sym2::new(a[0], a[1], a[2])
    }
}

impl Sym2<Lanes> {
    /// Gathers one tensor per lane.
    #[inline(always)]
    pub fn gather(f: impl Fn(usize) -> Sym2) -> Self {
        let t: [Sym2; LANES] = std::array::from_fn(f);
        Sym2 {
            xx: Lanes::from_fn(|l| t[l].xx),
            xy: Lanes::from_fn(|l| t[l].xy),
            yy: Lanes::from_fn(|l| t[l].yy),
        }
    }
    /// The tensor of lane `l`.
    #[inline(always)]
    pub fn lane(&self, l: usize) -> Sym2 {
        Sym2::new(self.xx.0[l], self.xy.0[l], self.yy.0[l])
    }
}

impl<T: Real> Sym2<T> {
    /// Builds `[[xx, xy], [xy, yy]]`.
    #[inline(always)]
    pub const fn new(xx: T, xy: T, yy: T) -> Self {
        Sym2 { xx, xy, yy }
    }
    /// Trace.
    #[inline(always)]
    pub fn trace(self) -> T {
        self.xx + self.yy
    }
    /// Determinant.
    #[inline(always)]
    pub fn det(self) -> T {
        self.xx * self.yy - self.xy * self.xy
    }
    /// Adjugate det(A)·A⁻¹ = [[yy, −xy], [−xy, xx]].
    #[inline(always)]
    pub fn adjugate(self) -> Self {
        Sym2::new(self.yy, -self.xy, self.xx)
    }
    /// Inverse (no check: callers pass positive-definite tensors such as C).
    #[inline(always)]
    pub fn inverse(self) -> Self {
        let d = T::splat(1.0) / self.det();
        Sym2::new(self.yy * d, -self.xy * d, self.xx * d)
    }
    /// `a·self`.
    #[inline(always)]
    pub fn scale(self, a: T) -> Self {
        Sym2::new(a * self.xx, a * self.xy, a * self.yy)
    }
    /// `A·B·A` for symmetric A = `self` and symmetric B (the result is symmetric); used for
    /// C⁻¹ Ċ C⁻¹.
    #[inline(always)]
    pub fn sandwich(self, b: Sym2<T>) -> Self {
        // M = A·B
        let m00 = self.xx * b.xx + self.xy * b.xy;
        let m01 = self.xx * b.xy + self.xy * b.yy;
        let m10 = self.xy * b.xx + self.yy * b.xy;
        let m11 = self.xy * b.xy + self.yy * b.yy;
        // (A·B)·A
        Sym2::new(
            m00 * self.xx + m01 * self.xy,
            m00 * self.xy + m01 * self.yy,
            m10 * self.xy + m11 * self.yy,
        )
    }
    /// Double contraction `A : B = Σ_kl A_kl B_kl`.
    #[inline(always)]
    pub fn ddot(self, o: Sym2<T>) -> T {
        self.xx * o.xx + T::splat(2.0) * self.xy * o.xy + self.yy * o.yy
    }
}

impl<T: Real> Add for Sym2<T> {
    type Output = Sym2<T>;
    #[inline(always)]
    fn add(self, o: Sym2<T>) -> Sym2<T> {
        Sym2::new(self.xx + o.xx, self.xy + o.xy, self.yy + o.yy)
    }
}

impl<T: Real> Sub for Sym2<T> {
    type Output = Sym2<T>;
    #[inline(always)]
    fn sub(self, o: Sym2<T>) -> Sym2<T> {
        Sym2::new(self.xx - o.xx, self.xy - o.xy, self.yy - o.yy)
    }
}

/// `F·S` for F 3×2 and S symmetric 2×2 (the first Piola–Kirchhoff stress from S).
#[inline(always)]
pub fn mat32_mul_sym<T: Real>(f: &Mat32<T>, s: Sym2<T>) -> Mat32<T> {
    [
        row_mul_sym(&f[0], s),
        row_mul_sym(&f[1], s),
        row_mul_sym(&f[2], s),
    ]
}

/// One row of [`mat32_mul_sym`] (a function, not a closure, so that it is always inlined).
#[inline(always)]
fn row_mul_sym<T: Real>(r: &[T; 2], s: Sym2<T>) -> [T; 2] {
    [r[0] * s.xx + r[1] * s.xy, r[0] * s.xy + r[1] * s.yy]
}

/// `Fᵀ·F` (the right Cauchy–Green tensor when F is the deformation gradient).
#[inline(always)]
pub fn gram<T: Real>(f: &Mat32<T>) -> Sym2<T> {
    Sym2::new(
        f[0][0] * f[0][0] + f[1][0] * f[1][0] + f[2][0] * f[2][0],
        f[0][0] * f[0][1] + f[1][0] * f[1][1] + f[2][0] * f[2][1],
        f[0][1] * f[0][1] + f[1][1] * f[1][1] + f[2][1] * f[2][1],
    )
}

/// Cross product.
#[inline(always)]
pub fn cross<T: Real>(a: [T; 3], b: [T; 3]) -> [T; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
/// Dot product.
#[inline(always)]
pub fn dot<T: Real>(a: [T; 3], b: [T; 3]) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
/// `a − b`.
#[inline(always)]
pub fn sub3<T: Real>(a: [T; 3], b: [T; 3]) -> [T; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
/// `a + b`.
#[inline(always)]
pub fn add3<T: Real>(a: [T; 3], b: [T; 3]) -> [T; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
/// `s·a`.
#[inline(always)]
pub fn scale3<T: Real>(a: [T; 3], s: T) -> [T; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
/// Euclidean norm.
#[inline(always)]
pub fn norm3<T: Real>(a: [T; 3]) -> T {
    dot(a, a).sqrt()
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {

    /// The transpose moves every value to its place: the path the target compiles and the
    /// element-by-element one, against the definition.
    #[test]
    fn transpose8_is_the_transpose() {
        let rows: [Lanes; 8] =
            std::array::from_fn(|q| Lanes::from_fn(|l| (10 * q + l) as f64 + 0.5));
        #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
        let avx = Some(transpose8_avx(&rows));
        #[cfg(not(all(target_arch = "x86_64", target_feature = "avx")))]
        let avx: Option<[Lanes; 8]> = None;
        for t in [transpose8(&rows), transpose8_by_element(&rows)]
            .into_iter()
            .chain(avx)
        {
            for l in 0..8 {
                for q in 0..8 {
                    assert_eq!(t[l].0[q], rows[q].0[l], "({l}, {q})");
                }
            }
        }
    }
    use super::*;

    #[test]
    fn membrane_tensor_inverse_and_sandwich() {
        let a = Sym2::new(2.0, 0.3, 1.5);
        let i = a.inverse();
        // A·A⁻¹·A = A
        let s = a.sandwich(i);
        assert!((s - a).max_abs() < 1e-14);
        let b = Sym2::new(0.7, -0.2, 0.4);
        // sandwich against explicit product
        let m = [[a.xx, a.xy], [a.xy, a.yy]];
        let bm = [[b.xx, b.xy], [b.xy, b.yy]];
        let mut r = [[0.0; 2]; 2];
        for p in 0..2 {
            for q in 0..2 {
                for k in 0..2 {
                    for l in 0..2 {
                        r[p][q] += m[p][k] * bm[k][l] * m[l][q];
                    }
                }
            }
        }
        let s = a.sandwich(b);
        assert!((s.xx - r[0][0]).abs() < 1e-14);
        assert!((s.xy - r[0][1]).abs() < 1e-14);
        assert!((s.xy - r[1][0]).abs() < 1e-14);
        assert!((s.yy - r[1][1]).abs() < 1e-14);
    }
}
