//! Storage precision of the populations, and the arithmetic that goes with it: f64 storage is
//! computed in f64; f32 storage is computed in f32 in the vectorised interior rows ([`RowLane`],
//! 16 cells = one cache line per block) and in f64 in the wall planes and narrow boxes.
//! Populations are stored shifted by their rest weights (see [`crate::lattice`]), so f32
//! storage keeps ~7 significant digits of the *deviation* from rest rather than of 1/3.

use crate::lattice::{Lanes, Lanes32, Num};
use serde::{Deserialize, Serialize};

/// Storage precision of the populations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    F64,
    F32,
}

/// One cache line of cells as the vector kernel computes them: `L` lanes of the arithmetic
/// type that goes with the storage (f64 lanes for f64 storage, f32 lanes for f32 storage,
/// FluidX3D's choice: shifted populations keep f32 arithmetic accurate at small velocities).
pub trait RowLane<S>: Num {
    /// Cells per block: one 64-byte line of `S`.
    const L: usize;
    /// Lane l = f(l).
    fn gather(f: impl Fn(usize) -> S) -> Self;
    /// Lane l = f(l) for the (f64) force field.
    fn gather_f64(f: impl Fn(usize) -> f64) -> Self;
    /// Writes lane l to `p + l` with plain stores.
    ///
    /// # Safety
    /// `p` valid for `L` writes.
    unsafe fn store(self, p: *mut S);
    /// Writes the line with streaming stores where available.
    ///
    /// # Safety
    /// `p` valid for `L` writes and 64-byte aligned.
    unsafe fn stream(self, p: *mut S);
    /// Loads `L` consecutive values.
    ///
    /// # Safety
    /// `p` valid for `L` reads.
    unsafe fn load(p: *const S) -> Self;
    /// Lane l as f64.
    fn lane(&self, l: usize) -> f64;
}

impl RowLane<f64> for Lanes<8> {
    const L: usize = 8;
    #[inline(always)]
    fn gather(f: impl Fn(usize) -> f64) -> Self {
        Lanes(std::array::from_fn(f))
    }
    #[inline(always)]
    fn gather_f64(f: impl Fn(usize) -> f64) -> Self {
        Lanes(std::array::from_fn(f))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f64) {
        p.cast::<[f64; 8]>().write_unaligned(self.0);
    }
    #[inline(always)]
    unsafe fn stream(self, p: *mut f64) {
        f64::stream_line(p, &self.0);
    }
    #[inline(always)]
    unsafe fn load(p: *const f64) -> Self {
        Lanes(p.cast::<[f64; 8]>().read_unaligned())
    }
    #[inline(always)]
    fn lane(&self, l: usize) -> f64 {
        self.0[l]
    }
}

impl RowLane<f32> for Lanes32<16> {
    const L: usize = 16;
    #[inline(always)]
    fn gather(f: impl Fn(usize) -> f32) -> Self {
        Lanes32(std::array::from_fn(f))
    }
    #[inline(always)]
    fn gather_f64(f: impl Fn(usize) -> f64) -> Self {
        Lanes32(std::array::from_fn(|l| f(l) as f32))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32) {
        p.cast::<[f32; 16]>().write_unaligned(self.0);
    }
    #[inline(always)]
    unsafe fn stream(self, p: *mut f32) {
        #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
        {
            use std::arch::x86_64::*;
            _mm256_stream_ps(p, _mm256_loadu_ps(self.0.as_ptr()));
            _mm256_stream_ps(p.add(8), _mm256_loadu_ps(self.0.as_ptr().add(8)));
        }
        #[cfg(not(all(target_arch = "x86_64", target_feature = "avx")))]
        self.store(p);
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        Lanes32(p.cast::<[f32; 16]>().read_unaligned())
    }
    #[inline(always)]
    fn lane(&self, l: usize) -> f64 {
        self.0[l] as f64
    }
}

/// A floating-point type the population arrays can be stored in.
pub trait Storage: Copy + Send + Sync + Default + 'static {
    /// The vector kernel's block type for this storage.
    type Lane: RowLane<Self>;
    /// Name used in reports (`"f64"`, `"f32"`).
    const NAME: &'static str;
    /// Does [`Storage::stream_line`] bypass the caches on this build?
    const STREAMING_STORES: bool = false;
    fn load(self) -> f64;
    fn store(v: f64) -> Self;
    /// Bytes of one stored value.
    const BYTES: usize;
    /// Appends the value's little-endian bytes (checkpoints store the exact bits).
    fn write_le(self, out: &mut Vec<u8>);
    /// The value of `BYTES` little-endian bytes.
    fn read_le(b: &[u8]) -> Self;

    /// Stores one 64-byte cache line of values at `p` (`v.len()` = `64 / size_of::<Self>()`:
    /// 8 f64 or 16 f32) bypassing the caches (non-temporal stores) where the CPU has them, so
    /// the destination lattice is written without first being read (no write-allocate) and
    /// the hardware prefetchers only have the 19 read streams to follow. Values are rounded
    /// exactly as by [`Storage::store`].
    ///
    /// # Safety
    /// `p` must be valid for `v.len()` writes and aligned to 64 bytes; call [`stream_fence`]
    /// before another thread reads the data.
    #[inline(always)]
    unsafe fn stream_line(p: *mut Self, v: &[f64]) {
        for (l, x) in v.iter().enumerate() {
            *p.add(l) = Self::store(*x);
        }
    }
}

/// Orders earlier non-temporal stores before anything that follows.
#[inline(always)]
pub fn stream_fence() {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
    // SAFETY: sfence has no preconditions.
    unsafe {
        std::arch::x86_64::_mm_sfence()
    }
}

impl Storage for f64 {
    type Lane = Lanes<8>;
    const NAME: &'static str = "f64";
    const BYTES: usize = 8;
    fn write_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn read_le(b: &[u8]) -> Self {
        let mut a = [0u8; 8];
        a.copy_from_slice(&b[..8]);
        f64::from_le_bytes(a)
    }
    const STREAMING_STORES: bool = cfg!(all(target_arch = "x86_64", target_feature = "avx"));
    #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
    #[inline(always)]
    unsafe fn stream_line(p: *mut Self, v: &[f64]) {
        use std::arch::x86_64::*;
        debug_assert_eq!(v.len(), 8);
        _mm256_stream_pd(p, _mm256_loadu_pd(v.as_ptr()));
        _mm256_stream_pd(p.add(4), _mm256_loadu_pd(v.as_ptr().add(4)));
    }
    #[inline(always)]
    fn load(self) -> f64 {
        self
    }
    #[inline(always)]
    fn store(v: f64) -> Self {
        v
    }
}

impl Storage for f32 {
    type Lane = Lanes32<16>;
    const NAME: &'static str = "f32";
    const BYTES: usize = 4;
    fn write_le(self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
    fn read_le(b: &[u8]) -> Self {
        let mut a = [0u8; 4];
        a.copy_from_slice(&b[..4]);
        f32::from_le_bytes(a)
    }
    const STREAMING_STORES: bool = cfg!(all(target_arch = "x86_64", target_feature = "avx"));
    #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
    #[inline(always)]
    unsafe fn stream_line(p: *mut Self, v: &[f64]) {
        use std::arch::x86_64::*;
        debug_assert_eq!(v.len(), 16);
        // Both halves of the line back to back: the write-combining buffer fills at once.
        for h in 0..2 {
            let lo = _mm256_cvtpd_ps(_mm256_loadu_pd(v.as_ptr().add(8 * h)));
            let hi = _mm256_cvtpd_ps(_mm256_loadu_pd(v.as_ptr().add(8 * h + 4)));
            _mm256_stream_ps(p.add(8 * h), _mm256_set_m128(hi, lo));
        }
    }
    #[inline(always)]
    fn load(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn store(v: f64) -> Self {
        v as f32
    }
}

/// A population buffer whose first element is 64-byte aligned (so rows whose start is a
/// multiple of 8 elements can be written with aligned non-temporal stores).
pub struct AlignedBuf<S> {
    data: Vec<S>,
    off: usize,
    len: usize,
}

impl<S: Storage> AlignedBuf<S> {
    pub fn new(len: usize) -> Self {
        let pad = 64 / std::mem::size_of::<S>();
        let data = vec![S::default(); len + pad];
        let off = data.as_ptr().align_offset(64).min(pad);
        Self { data, off, len }
    }
}

impl<S> std::ops::Deref for AlignedBuf<S> {
    type Target = [S];
    fn deref(&self) -> &[S] {
        &self.data[self.off..self.off + self.len]
    }
}

impl<S> std::ops::DerefMut for AlignedBuf<S> {
    fn deref_mut(&mut self) -> &mut [S] {
        &mut self.data[self.off..self.off + self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streamed_stores_round_like_plain_stores() {
        let v: Vec<f64> = (0..16)
            .map(|k| (k as f64 - 7.3) * 0.137 + 1e-9 * k as f64)
            .collect();
        let mut a = AlignedBuf::<f32>::new(16);
        unsafe { f32::stream_line(a.as_mut_ptr(), &v) };
        stream_fence();
        for l in 0..16 {
            assert_eq!(a[l].to_bits(), f32::store(v[l]).to_bits());
        }
        let mut b = AlignedBuf::<f64>::new(8);
        unsafe { f64::stream_line(b.as_mut_ptr(), &v[..8]) };
        stream_fence();
        assert_eq!(&b[..], &v[..8]);
        assert_eq!(a.as_ptr() as usize % 64, 0);
    }
}
