//! SPEC §2 "Networks": a 24-input, H-hidden (logistic sigmoid), 1-output (linear) MLP on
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

#[inline]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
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

    /// Add `delta` to the output bias (optimistic initial values).
    pub fn shift_output(&mut self, delta: f32) {
        self.b2 += delta;
    }

    pub fn forward(&self, s: &Input) -> Activation<H> {
        let mut hidden = self.w1 * s + self.b1;
        hidden.apply(|h| *h = sigmoid(*h));
        let output = self.w2.dot(&hidden) + self.b2;
        Activation { hidden, output }
    }

    pub fn output(&self, s: &Input) -> f32 {
        self.forward(s).output
    }

    /// One SGD step on ½(y − target)², given the activations of `s` under the current
    /// weights.
    pub fn train_with(&mut self, s: &Input, act: &Activation<H>, target: f32, rate: f32) {
        let err = act.output - target;
        let step = rate * err;
        // Hidden deltas use the output weights before this update.
        let mut delta = self.w2.component_mul(&act.hidden);
        delta.zip_apply(&act.hidden, |d, h| *d *= 1.0 - h);
        self.w2.axpy(-step, &act.hidden, 1.0);
        self.b2 -= step;
        self.w1.ger(-step, &delta, s, 1.0);
        self.b1.axpy(-step, &delta, 1.0);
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
