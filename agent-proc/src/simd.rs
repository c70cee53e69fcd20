//! Vectors of 16 and 8 f32 lanes for the stacked networks' matrix loops: AVX-512 and AVX
//! registers when the build targets them (`-C target-cpu=native`), plain arrays
//! otherwise. The compiler, left alone, vectorised the column loops across columns with
//! gathers and scatters (a stride of 12·H floats): explicit lanes keep one vector per
//! run of rows. Only lane-wise IEEE add and multiply (no fused multiply-add), so every
//! lane computes what the scalar code does, bit for bit, and an 8 × 8 transpose that
//! only moves values (for the outputs, a lane per network).

/// One register of `$n` lanes: the same five lane-wise operations for every width, named
/// by its intrinsics.
#[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
macro_rules! register_lanes {
    ($name:ident, $reg:ty, $n:literal, $set1:ident, $loadu:ident, $storeu:ident, $add:ident, $mul:ident) => {
        #[derive(Clone, Copy)]
        pub struct $name($reg);

        impl $name {
            #[inline(always)]
            pub fn splat(x: f32) -> $name {
                // SAFETY: this module is compiled only when the build enables the feature.
                $name(unsafe { $set1(x) })
            }
            #[inline(always)]
            pub fn load(s: &[f32]) -> $name {
                assert!(s.len() >= $n);
                // SAFETY: $n floats are readable at s (checked above); unaligned loads are fine.
                $name(unsafe { $loadu(s.as_ptr()) })
            }
            #[inline(always)]
            pub fn store(self, s: &mut [f32]) {
                assert!(s.len() >= $n);
                // SAFETY: $n floats are writable at s (checked above).
                unsafe { $storeu(s.as_mut_ptr(), self.0) }
            }
            #[inline(always)]
            pub fn add(self, o: $name) -> $name {
                // SAFETY: this module is compiled only when the build enables the feature.
                $name(unsafe { $add(self.0, o.0) })
            }
            #[inline(always)]
            pub fn mul(self, o: $name) -> $name {
                // SAFETY: this module is compiled only when the build enables the feature.
                $name(unsafe { $mul(self.0, o.0) })
            }
        }
    };
}

/// Eight lanes in one AVX register (both x86 builds).
#[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
mod avx {
    use std::arch::x86_64::*;
    register_lanes!(
        F8,
        __m256,
        8,
        _mm256_set1_ps,
        _mm256_loadu_ps,
        _mm256_storeu_ps,
        _mm256_add_ps,
        _mm256_mul_ps
    );

    /// The 8 × 8 matrix whose rows are `r`, transposed: lane k of row j of the result is
    /// lane j of `r[k]` (shuffles only, so every value keeps its bits).
    #[inline(always)]
    pub fn transpose8(r: [F8; 8]) -> [F8; 8] {
        // SAFETY: this module is compiled only when the build enables AVX.
        unsafe {
            let t0 = _mm256_unpacklo_ps(r[0].0, r[1].0);
            let t1 = _mm256_unpackhi_ps(r[0].0, r[1].0);
            let t2 = _mm256_unpacklo_ps(r[2].0, r[3].0);
            let t3 = _mm256_unpackhi_ps(r[2].0, r[3].0);
            let t4 = _mm256_unpacklo_ps(r[4].0, r[5].0);
            let t5 = _mm256_unpackhi_ps(r[4].0, r[5].0);
            let t6 = _mm256_unpacklo_ps(r[6].0, r[7].0);
            let t7 = _mm256_unpackhi_ps(r[6].0, r[7].0);
            let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
            let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
            let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
            let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
            let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
            let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
            let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
            let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
            [
                F8(_mm256_permute2f128_ps::<0x20>(u0, u4)),
                F8(_mm256_permute2f128_ps::<0x20>(u1, u5)),
                F8(_mm256_permute2f128_ps::<0x20>(u2, u6)),
                F8(_mm256_permute2f128_ps::<0x20>(u3, u7)),
                F8(_mm256_permute2f128_ps::<0x31>(u0, u4)),
                F8(_mm256_permute2f128_ps::<0x31>(u1, u5)),
                F8(_mm256_permute2f128_ps::<0x31>(u2, u6)),
                F8(_mm256_permute2f128_ps::<0x31>(u3, u7)),
            ]
        }
    }
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
mod imp {
    pub use super::avx::{transpose8, F8};
    use std::arch::x86_64::*;
    register_lanes!(
        F16,
        __m512,
        16,
        _mm512_set1_ps,
        _mm512_loadu_ps,
        _mm512_storeu_ps,
        _mm512_add_ps,
        _mm512_mul_ps
    );
}

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx",
    not(target_feature = "avx512f")
))]
mod imp {
    pub use super::avx::{transpose8, F8};

    /// Sixteen lanes as two AVX registers.
    #[derive(Clone, Copy)]
    pub struct F16(F8, F8);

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
        pub fn mul(self, o: Self) -> Self {
            Lanes(std::array::from_fn(|i| self.0[i] * o.0[i]))
        }
    }

    /// The 8 × 8 matrix whose rows are `r`, transposed.
    #[inline(always)]
    pub fn transpose8(r: [F8; 8]) -> [F8; 8] {
        std::array::from_fn(|j| Lanes(std::array::from_fn(|k| r[k].0[j])))
    }
}

pub(crate) use imp::{transpose8, F16, F8};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose8_moves_lane_j_of_row_k_to_lane_k_of_row_j() {
        let m: [[f32; 8]; 8] =
            std::array::from_fn(|k| std::array::from_fn(|j| (10 * k + j) as f32));
        let rows: [F8; 8] = std::array::from_fn(|k| F8::load(&m[k]));
        for (j, row) in transpose8(rows).iter().enumerate() {
            let mut got = [0.0f32; 8];
            row.store(&mut got);
            let want: [f32; 8] = std::array::from_fn(|k| m[k][j]);
            assert_eq!(got, want, "row {j}");
        }
    }
}
