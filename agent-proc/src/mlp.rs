//! docs/model.md §5: a 24-input, H-hidden (logistic sigmoid), 1-output (linear) MLP on
//! nalgebra static matrices, trained by one SGD step on ½(y − target)² per call. No heap
//! allocation anywhere: every matrix lives inline.

use affectrl_shared::messages::PERCEPT_LEN;
use nalgebra::{SMatrix, SVector};
use rand::Rng;

/// A percept as a column vector.
pub type Input = SVector<f32, PERCEPT_LEN>;

/// One network.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp<const H: usize> {
    w1: SMatrix<f32, H, PERCEPT_LEN>,
    b1: SVector<f32, H>,
    w2: SVector<f32, H>,
    b2: f32,
}

/// The activations of one forward pass, reusable for training while the weights have
/// not changed since.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Activation<const H: usize> {
    pub hidden: SVector<f32, H>,
    pub output: f32,
}

impl<const H: usize> Default for Activation<H> {
    fn default() -> Self {
        Activation {
            hidden: SVector::zeros(),
            output: 0.0,
        }
    }
}

// The constants of `fast_exp` and `fast_exp_neg`: ln 2 split in a high part exact in a
// few bits and the rest (Cody-Waite).
const LOG2E: f32 = std::f32::consts::LOG2_E;
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
// Adding 1.5·2^23 rounds x·log2(e) to the nearest integer n and leaves n in the low
// mantissa bits: integer-only work the compiler vectorises.
const SHIFTER: f32 = 12_582_912.0;

/// e^x for f32 without branches or calls, so the hidden layer's 24 sigmoids vectorise
/// (libm's expf is a call per element and was a third of the step time). Cody-Waite
/// range reduction and a degree-6 polynomial: relative error below 2e-7 on [−87, 88].
/// The definition `fast_exp_neg` (what the sigmoid uses) is tested against.
#[cfg(test)]
fn fast_exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2E + SHIFTER;
    let n = shifted - SHIFTER;
    let r = x - n * LN2_HI - n * LN2_LO;
    // exp(r) on [−ln2/2, ln2/2] by its Taylor polynomial (Horner form).
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let n_bits = shifted.to_bits().wrapping_sub(SHIFTER.to_bits());
    let scale = f32::from_bits(n_bits.wrapping_add(127) << 23);
    p * scale
}

/// `fast_exp(−x)` bit for bit, without negating x first: −x clamped to [−87, 88] is −c
/// for c = x clamped to [−88, 87], and every step of `fast_exp` on −c equals the same
/// step on c with the sign moved into a constant or an addition turned into a
/// subtraction (a product's and a sum's rounding are symmetric in sign): the shifted
/// value is c·(−log2 e) + shifter, the reduced argument r = −u for u = c + n·ln2_hi +
/// n·ln2_lo, and each Horner step a + r·q becomes a − u·q. One instruction fewer per
/// vector of sigmoids, and one constant fewer held in registers.
#[inline(always)]
fn fast_exp_neg(x: f32) -> f32 {
    let c = x.clamp(-88.0, 87.0);
    let shifted = c * -LOG2E + SHIFTER;
    let n = shifted - SHIFTER;
    let u = c + n * LN2_HI + n * LN2_LO;
    let p = 1.0
        - u * (1.0
            - u * (0.5
                - u * (1.0 / 6.0 - u * (1.0 / 24.0 - u * (1.0 / 120.0 - u * (1.0 / 720.0))))));
    let n_bits = shifted.to_bits().wrapping_sub(SHIFTER.to_bits());
    let scale = f32::from_bits(n_bits.wrapping_add(127) << 23);
    p * scale
}

/// The logistic sigmoid 1 / (1 + e^−x).
#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + fast_exp_neg(x))
}

impl<const H: usize> Mlp<H> {
    /// Weights and biases uniform in [−range, range], drawn in a fixed order (w1 row by
    /// row, b1, w2, b2) so a seed fixes every network.
    pub fn random(rng: &mut impl Rng, range: f32) -> Mlp<H> {
        let mut draw = || {
            if range > 0.0 {
                rng.random_range(-range..=range)
            } else {
                0.0
            }
        };
        let mut w1 = SMatrix::<f32, H, PERCEPT_LEN>::zeros();
        for r in 0..H {
            for c in 0..PERCEPT_LEN {
                w1[(r, c)] = draw();
            }
        }
        let b1 = SVector::<f32, H>::from_fn(|_, _| draw());
        let w2 = SVector::<f32, H>::from_fn(|_, _| draw());
        let b2 = draw();
        Mlp { w1, b1, w2, b2 }
    }

    /// (w1, b1, w2, b2), for the stacked copy of the networks (`stacked_nets`).
    pub(crate) fn parts(
        &self,
    ) -> (
        &SMatrix<f32, H, PERCEPT_LEN>,
        &SVector<f32, H>,
        &SVector<f32, H>,
        f32,
    ) {
        (&self.w1, &self.b1, &self.w2, self.b2)
    }

    #[cfg(test)]
    pub(crate) fn from_parts(
        w1: SMatrix<f32, H, PERCEPT_LEN>,
        b1: SVector<f32, H>,
        w2: SVector<f32, H>,
        b2: f32,
    ) -> Mlp<H> {
        Mlp { w1, b1, w2, b2 }
    }

    /// Add `delta` to the output bias (optimistic initial values).
    pub fn shift_output(&mut self, delta: f32) {
        self.b2 += delta;
    }

    pub fn forward(&self, s: &Input) -> Activation<H> {
        // Column by column (w1 is column-major): H contiguous multiply-adds per input,
        // which the compiler turns into vector FMAs.
        let mut acc = [0.0f32; H];
        acc.copy_from_slice(self.b1.as_slice());
        for (column, &x) in self.w1.as_slice().chunks_exact(H).zip(s.iter()) {
            for (a, &w) in acc.iter_mut().zip(column) {
                *a += w * x;
            }
        }
        for a in &mut acc {
            *a = sigmoid(*a);
        }
        let mut output = self.b2;
        for (&h, &w) in acc.iter().zip(self.w2.iter()) {
            output += h * w;
        }
        Activation {
            hidden: SVector::from(acc),
            output,
        }
    }

    pub fn output(&self, s: &Input) -> f32 {
        self.forward(s).output
    }

    /// One SGD step on ½(y − target)², given the activations of `s` under the current
    /// weights.
    pub fn train_with(&mut self, s: &Input, act: &Activation<H>, target: f32, rate: f32) {
        let step = rate * (act.output - target);
        // Hidden deltas use the output weights before this update: δ_j = w2_j·h_j·(1 − h_j).
        let mut delta = [0.0f32; H];
        for ((d, &w), &h) in delta.iter_mut().zip(self.w2.iter()).zip(act.hidden.iter()) {
            *d = step * w * h * (1.0 - h);
        }
        for (w, &h) in self.w2.iter_mut().zip(act.hidden.iter()) {
            *w -= step * h;
        }
        self.b2 -= step;
        for (column, &x) in self.w1.as_mut_slice().chunks_exact_mut(H).zip(s.iter()) {
            for (w, &d) in column.iter_mut().zip(&delta) {
                *w -= d * x;
            }
        }
        for (b, &d) in self.b1.iter_mut().zip(&delta) {
            *b -= d;
        }
    }

    /// One SGD step on ½(y − target)² at `s`.
    pub fn train(&mut self, s: &Input, target: f32, rate: f32) {
        let act = self.forward(s);
        self.train_with(s, &act, target, rate);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn fast_exp_matches_libm() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let want = f64::from(x).exp();
            let got = f64::from(fast_exp(x));
            worst = worst.max(((got - want) / want).abs());
            x += 0.0137;
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
        assert_eq!(sigmoid(0.0), 0.5);
    }

    #[test]
    fn negated_exp_equals_exp_of_the_negation_bit_for_bit() {
        let mut x = -120.0f32;
        let mut checked = 0;
        while x < 120.0 {
            for v in [x, -x, x * 1e-3, x * 1e-7] {
                let (got, want) = (fast_exp_neg(v), fast_exp(-v));
                assert_eq!(got.to_bits(), want.to_bits(), "x = {v}: {got} vs {want}");
                checked += 1;
            }
            x += 0.000_37;
        }
        for v in [
            0.0,
            -0.0,
            87.0,
            -87.0,
            88.0,
            -88.0,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
        ] {
            assert_eq!(fast_exp_neg(v).to_bits(), fast_exp(-v).to_bits(), "x = {v}");
        }
        assert!(fast_exp_neg(f32::NAN).is_nan() && fast_exp(-f32::NAN).is_nan());
        assert!(checked > 2_000_000);
    }

    fn input(v: f32) -> Input {
        Input::from_fn(|i, _| v * (i as f32 + 1.0) / 24.0)
    }

    #[test]
    fn init_lies_in_range_and_depends_on_seed() {
        let a: Mlp<24> = Mlp::random(&mut Pcg64Mcg::new(1), 0.1);
        let b: Mlp<24> = Mlp::random(&mut Pcg64Mcg::new(1), 0.1);
        let c: Mlp<24> = Mlp::random(&mut Pcg64Mcg::new(2), 0.1);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.w1.iter().chain(a.w2.iter()).all(|w| w.abs() <= 0.1));
    }

    #[test]
    fn training_moves_output_toward_target() {
        let mut m: Mlp<24> = Mlp::random(&mut Pcg64Mcg::new(3), 0.1);
        let s = input(1.0);
        let before = m.output(&s);
        m.train(&s, 5.0, 0.1);
        let after = m.output(&s);
        assert!(after > before && after < 5.0, "{before} → {after}");
        for _ in 0..500 {
            m.train(&s, 5.0, 0.1);
        }
        assert!((m.output(&s) - 5.0).abs() < 1e-3);
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let m: Mlp<8> = Mlp::random(&mut Pcg64Mcg::new(4), 0.5);
        let s = input(0.7);
        let target = 1.3;
        let loss = |m: &Mlp<8>| 0.5 * (m.output(&s) - target).powi(2);
        // A tiny SGD step changes the loss by −rate·|grad|²; compare with the numeric
        // gradient of the output bias and one first-layer weight.
        let mut trained = m.clone();
        trained.train(&s, target, 1e-3);
        let eps = 1e-2f32;
        let mut plus = m.clone();
        plus.b2 += eps;
        let mut minus = m.clone();
        minus.b2 -= eps;
        let g_b2 = (loss(&plus) - loss(&minus)) / (2.0 * eps);
        assert!(((m.b2 - trained.b2) / 1e-3 - g_b2).abs() < 1e-3);
        let mut plus = m.clone();
        plus.w1[(2, 5)] += eps;
        let mut minus = m.clone();
        minus.w1[(2, 5)] -= eps;
        let g_w = (loss(&plus) - loss(&minus)) / (2.0 * eps);
        let got = (m.w1[(2, 5)] - trained.w1[(2, 5)]) / 1e-3;
        assert!((got - g_w).abs() < 1e-3, "{got} vs {g_w}");
    }
}
