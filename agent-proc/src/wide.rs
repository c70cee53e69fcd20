//! Vectors of 16 and 8 f32 lanes for the stacked networks' matrix loops: AVX-512 and AVX
//! registers when the build targets them (`-C target-cpu=native`), plain arrays
//! otherwise. The compiler, left alone, vectorised the column loops across columns with
//! gathers and scatters (a stride of 12·H floats): explicit lanes keep one vector per
//! run of rows. Only lane-wise IEEE add, subtract and multiply (no fused multiply-add),
//! so every lane computes what the scalar code does, bit for bit.

#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
mod imp {
    use std::arch::x86_64::*;

    #[derive(Clone, Copy)]
    pub struct F16(__m512);
    #[derive(Clone, Copy)]
    pub struct F8(__m256);

    impl F16 {
        #[inline(always)]
        pub fn splat(x: f32) -> F16 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F16(unsafe { _mm512_set1_ps(x) })
        }
        #[inline(always)]
        pub fn load(s: &[f32]) -> F16 {
            assert!(s.len() >= 16);
            // SAFETY: 16 floats are readable at s (checked above); unaligned loads are fine.
            F16(unsafe { _mm512_loadu_ps(s.as_ptr()) })
        }
        #[inline(always)]
        pub fn store(self, s: &mut [f32]) {
            assert!(s.len() >= 16);
            // SAFETY: 16 floats are writable at s (checked above).
            unsafe { _mm512_storeu_ps(s.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        pub fn add(self, o: F16) -> F16 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F16(unsafe { _mm512_add_ps(self.0, o.0) })
        }
        #[inline(always)]
        pub fn sub(self, o: F16) -> F16 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F16(unsafe { _mm512_sub_ps(self.0, o.0) })
        }
        #[inline(always)]
        pub fn mul(self, o: F16) -> F16 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F16(unsafe { _mm512_mul_ps(self.0, o.0) })
        }
    }

    impl F8 {
        #[inline(always)]
        pub fn splat(x: f32) -> F8 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F8(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        pub fn load(s: &[f32]) -> F8 {
            assert!(s.len() >= 8);
            // SAFETY: 8 floats are readable at s (checked above).
            F8(unsafe { _mm256_loadu_ps(s.as_ptr()) })
        }
        #[inline(always)]
        pub fn store(self, s: &mut [f32]) {
            assert!(s.len() >= 8);
            // SAFETY: 8 floats are writable at s (checked above).
            unsafe { _mm256_storeu_ps(s.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        pub fn add(self, o: F8) -> F8 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F8(unsafe { _mm256_add_ps(self.0, o.0) })
        }
        #[inline(always)]
        pub fn sub(self, o: F8) -> F8 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F8(unsafe { _mm256_sub_ps(self.0, o.0) })
        }
        #[inline(always)]
        pub fn mul(self, o: F8) -> F8 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F8(unsafe { _mm256_mul_ps(self.0, o.0) })
        }
    }
}

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx",
    not(target_feature = "avx512f")
))]
mod imp {
    use std::arch::x86_64::*;

    #[derive(Clone, Copy)]
    pub struct F8(__m256);
    /// Two AVX registers.
    #[derive(Clone, Copy)]
    pub struct F16(F8, F8);

    impl F8 {
        #[inline(always)]
        pub fn splat(x: f32) -> F8 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F8(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        pub fn load(s: &[f32]) -> F8 {
            assert!(s.len() >= 8);
            // SAFETY: 8 floats are readable at s (checked above).
            F8(unsafe { _mm256_loadu_ps(s.as_ptr()) })
        }
        #[inline(always)]
        pub fn store(self, s: &mut [f32]) {
            assert!(s.len() >= 8);
            // SAFETY: 8 floats are writable at s (checked above).
            unsafe { _mm256_storeu_ps(s.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        pub fn add(self, o: F8) -> F8 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F8(unsafe { _mm256_add_ps(self.0, o.0) })
        }
        #[inline(always)]
        pub fn sub(self, o: F8) -> F8 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F8(unsafe { _mm256_sub_ps(self.0, o.0) })
        }
        #[inline(always)]
        pub fn mul(self, o: F8) -> F8 {
            // SAFETY: this module is compiled only when the build enables the feature.
            F8(unsafe { _mm256_mul_ps(self.0, o.0) })
        }
    }

    impl F16 {
        #[inline(always)]
        pub fn splat(x: f32) -> F16 {
            F16(F8::splat(x), F8::splat(x))
        }
        #[inline(always)]
        pub fn load(s: &[f32]) -> F16 {
            F16(F8::load(&s[..8]), F8::load(&s[8..16]))
        }
        #[inline(always)]
        pub fn store(self, s: &mut [f32]) {
            self.0.store(&mut s[..8]);
            self.1.store(&mut s[8..16]);
        }
        #[inline(always)]
        pub fn add(self, o: F16) -> F16 {
            F16(self.0.add(o.0), self.1.add(o.1))
        }
        #[inline(always)]
        pub fn sub(self, o: F16) -> F16 {
            F16(self.0.sub(o.0), self.1.sub(o.1))
        }
        #[inline(always)]
        pub fn mul(self, o: F16) -> F16 {
            F16(self.0.mul(o.0), self.1.mul(o.1))
        }
    }
}

#[cfg(not(all(target_arch = "x86_64", target_feature = "avx")))]
mod imp {
    /// N lanes as an array: lane-wise loops the compiler may vectorise.
    #[derive(Clone, Copy)]
    pub struct Lanes<const N: usize>([f32; N]);
    pub type F16 = Lanes<16>;
    pub type F8 = Lanes<8>;

    impl<const N: usize> Lanes<N> {
        #[inline(always)]
        pub fn splat(x: f32) -> Self {
            Lanes([x; N])
        }
        #[inline(always)]
        pub fn load(s: &[f32]) -> Self {
            Lanes(s[..N].try_into().expect("N lanes"))
        }
        #[inline(always)]
        pub fn store(self, s: &mut [f32]) {
            s[..N].copy_from_slice(&self.0);
        }
        #[inline(always)]
        pub fn add(self, o: Self) -> Self {
            Lanes(std::array::from_fn(|i| self.0[i] + o.0[i]))
        }
        #[inline(always)]
        pub fn sub(self, o: Self) -> Self {
            Lanes(std::array::from_fn(|i| self.0[i] - o.0[i]))
        }
        #[inline(always)]
        pub fn mul(self, o: Self) -> Self {
            Lanes(std::array::from_fn(|i| self.0[i] * o.0[i]))
        }
    }
}

pub(crate) use imp::{F16, F8};
