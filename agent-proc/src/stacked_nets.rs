//! The agent's networks stacked: all of them read the same 24 inputs, so their
//! first layers form one column-major matrix with 12·H rows, and the hidden layer of every
//! network at a state is one matrix-vector product whose rows the compiler vectorises at
//! full width. Networks can also be evaluated or trained one by one, on their own rows.
//!
//! Every output keeps the summation order of `Mlp::forward` / `Mlp::train_with` (bias
//! first, then inputs 0..24, separate multiply and add), so results are bit-identical to
//! the per-network code: the tests below check it.

use crate::mlp::{sigmoid, Mlp};
use crate::simd::{transpose8, F16, F8};
use affectrl_shared::messages::{Percept, PERCEPT_LEN};
use affectrl_shared::ACTIONS;

/// Network slots: V, Q_0..4, N_0..4, R (R only in setting c).
pub(crate) const SLOTS: usize = 2 + 2 * ACTIONS;
pub(crate) const V: usize = 0;
pub(crate) const R: usize = SLOTS - 1;

pub(crate) const fn q(a: usize) -> usize {
    1 + a
}

pub(crate) const fn n(a: usize) -> usize {
    1 + ACTIONS + a
}

/// A set of slots as bits.
pub(crate) type Nets = u16;

pub(crate) const fn bit(slot: usize) -> Nets {
    1 << slot
}

/// Rows per register block of the stacked product: enough independent add chains in
/// flight without spilling accumulators: 8 of the 32 AVX-512 registers, or 12 of the 16
/// AVX2 ones (16 AVX2 accumulators left no register for the input and its product, and
/// the loop spent more instructions moving registers than adding).
#[cfg(target_feature = "avx512f")]
const BLOCK: usize = 128;
#[cfg(not(target_feature = "avx512f"))]
const BLOCK: usize = 96;
/// The smallest block: one AVX-512 vector.
const LANES: usize = 16;
/// Slots per group of `forward_nets`: three slots of 24 rows keep nine AVX vectors of
/// accumulators in registers.
const GROUP: usize = 3;

/// The activations of every slot at one state (on cache lines of their own, as
/// [`Aligned`] says why).
#[derive(Debug, Clone, PartialEq)]
#[repr(C, align(64))]
pub(crate) struct Acts<const H: usize> {
    pub hidden: [[f32; H]; SLOTS],
    pub output: [f32; SLOTS],
}

impl<const H: usize> Default for Acts<H> {
    fn default() -> Self {
        Acts {
            hidden: [[0.0; H]; SLOTS],
            output: [0.0; SLOTS],
        }
    }
}

/// On a cache line of its own: where a vector load of a row starts relative to a line
/// is then the same for every agent, whatever address the allocator returned (4 % more
/// steps/s on one thread, 9 % on two: docs/architecture.md).
#[derive(Debug, Clone, PartialEq)]
#[repr(C, align(64))]
pub(crate) struct Aligned<T>(pub T);

impl<T> std::ops::Deref for Aligned<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.0
    }
}

impl<T> std::ops::DerefMut for Aligned<T> {
    fn deref_mut(&mut self) -> &mut T {
        &mut self.0
    }
}

/// The weights of all slots. Row `slot·H + j` is hidden unit j of that slot.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StackedNets<const H: usize> {
    /// w1[c] is input c's column over all rows (the stacked matrix, column-major).
    w1: Box<Aligned<W1<H>>>,
    b1: Box<Aligned<[[f32; H]; SLOTS]>>,
    w2: Box<Aligned<[[f32; H]; SLOTS]>>,
    b2: [f32; SLOTS],
    /// Slots in use (R last): rows beyond them stay zero.
    used: usize,
}

impl<const H: usize> StackedNets<H> {
    /// The networks in slot order (V, Q_0..4, N_0..4 and optionally R).
    pub fn new(nets: &[Mlp<H>]) -> StackedNets<H> {
        assert!(nets.len() == SLOTS || nets.len() == SLOTS - 1);
        let mut s = StackedNets {
            w1: Box::new(Aligned([[[0.0; H]; SLOTS]; PERCEPT_LEN])),
            b1: Box::new(Aligned([[0.0; H]; SLOTS])),
            w2: Box::new(Aligned([[0.0; H]; SLOTS])),
            b2: [0.0; SLOTS],
            used: nets.len(),
        };
        for (slot, net) in nets.iter().enumerate() {
            let (w1, b1, w2, b2) = net.parts();
            for (c, column) in s.w1.iter_mut().enumerate() {
                for (j, w) in column[slot].iter_mut().enumerate() {
                    *w = w1[(j, c)];
                }
            }
            s.b1[slot].copy_from_slice(b1.as_slice());
            s.w2[slot].copy_from_slice(w2.as_slice());
            s.b2[slot] = b2;
        }
        s
    }

    /// Slot `slot` as a separate network (for tests and inspection).
    #[cfg(test)]
    pub fn net(&self, slot: usize) -> Mlp<H> {
        let mut w1 = nalgebra::SMatrix::<f32, H, PERCEPT_LEN>::zeros();
        for (c, column) in self.w1.iter().enumerate() {
            for (j, &w) in column[slot].iter().enumerate() {
                w1[(j, c)] = w;
            }
        }
        Mlp::from_parts(
            w1,
            nalgebra::SVector::from(self.b1[slot]),
            nalgebra::SVector::from(self.w2[slot]),
            self.b2[slot],
        )
    }

    /// Every weight and bias, in one fixed order (checkpoints save and restore them).
    pub fn params_mut(&mut self) -> impl Iterator<Item = &mut f32> {
        let w1 = self.w1.iter_mut().flatten().flatten();
        let b1 = self.b1.iter_mut().flatten();
        let w2 = self.w2.iter_mut().flatten();
        w1.chain(b1).chain(w2).chain(self.b2.iter_mut())
    }

    /// Every weight and bias, in the order of [`StackedNets::params_mut`].
    pub fn params(&self) -> impl Iterator<Item = f32> + '_ {
        let w1 = self.w1.iter().flatten().flatten();
        let b1 = self.b1.iter().flatten();
        let w2 = self.w2.iter().flatten();
        w1.chain(b1).chain(w2).chain(self.b2.iter()).copied()
    }

    /// Slots in use (11, or 12 with R).
    pub fn used(&self) -> usize {
        self.used
    }

    /// Whether slot R holds a network.
    pub fn has_r(&self) -> bool {
        self.used == SLOTS
    }

    /// All slots in use.
    pub fn all(&self) -> Nets {
        ((1u32 << self.used) - 1) as Nets
    }

    /// One stacked pass: every slot in use at `x`.
    pub fn forward_all(&self, x: &Percept, acts: &mut Acts<H>) {
        let rows = (self.used * H).next_multiple_of(LANES).min(SLOTS * H);
        let hidden = acts.hidden.as_flattened_mut();
        let mut start = 0;
        while start + BLOCK <= rows {
            self.hidden_rows::<BLOCK>(start, x, hidden);
            start += BLOCK;
        }
        // The rest as one block of its own size (a multiple of 16 for every hidden size
        // the config allows).
        match rows - start {
            0 => {}
            16 => self.hidden_rows::<16>(start, x, hidden),
            32 => self.hidden_rows::<32>(start, x, hidden),
            48 => self.hidden_rows::<48>(start, x, hidden),
            64 => self.hidden_rows::<64>(start, x, hidden),
            80 => self.hidden_rows::<80>(start, x, hidden),
            #[cfg(target_feature = "avx512f")]
            96 => self.hidden_rows::<96>(start, x, hidden),
            #[cfg(target_feature = "avx512f")]
            112 => self.hidden_rows::<112>(start, x, hidden),
            _ => {
                while start < rows {
                    self.hidden_rows::<1>(start, x, hidden);
                    start += 1;
                }
            }
        }
        let slots: [usize; SLOTS] = std::array::from_fn(|k| k);
        for chunk in slots[..self.used].chunks(8) {
            self.outputs8(chunk, acts);
        }
    }

    /// Rows start..start+N of the stacked hidden layer at `x`, after the sigmoid.
    #[inline(always)]
    fn hidden_rows<const N: usize>(&self, start: usize, x: &Percept, hidden: &mut [f32]) {
        let b1 = &self.b1.as_flattened()[start..];
        let h = first_layer::<H, N>(&self.w1, start, b1, x);
        sigmoid_into(&h, &mut hidden[start..start + N]);
    }

    /// The slots in `nets` at `x`, each on its own rows, three at a time so that their
    /// rows' add chains (each in the order of `Mlp::forward`) run side by side instead
    /// of one slot waiting for the previous one's; then their outputs, up to 8 slots as
    /// the lanes of one vector (`outputs8`).
    pub fn forward_nets(&self, nets: Nets, x: &Percept, acts: &mut Acts<H>) {
        let mut slots = [0usize; SLOTS];
        let mut count = 0;
        let mut left = nets;
        while left != 0 {
            slots[count] = left.trailing_zeros() as usize;
            left &= left - 1;
            count += 1;
        }
        let mut done = 0;
        while count - done >= GROUP {
            let group: [usize; GROUP] = std::array::from_fn(|k| slots[done + k]);
            self.hidden_group(group, x, acts);
            done += GROUP;
        }
        match count - done {
            2 => self.hidden_group([slots[done], slots[done + 1]], x, acts),
            1 => self.hidden_group([slots[done]], x, acts),
            _ => {}
        }
        for chunk in slots[..count].chunks(8) {
            self.outputs8(chunk, acts);
        }
    }

    /// The hidden layers of the G slots in `slots` (distinct) at `x`.
    #[inline(always)]
    fn hidden_group<const G: usize>(&self, slots: [usize; G], x: &Percept, acts: &mut Acts<H>) {
        let mut hidden = first_layer_group(&self.w1, slots, &self.b1, x);
        // All G·H rows at once: whole vectors of sigmoids.
        for h in hidden.as_flattened_mut() {
            *h = sigmoid(*h);
        }
        for (&slot, h) in slots.iter().zip(&hidden) {
            acts.hidden[slot] = *h;
        }
    }

    /// The outputs of the slots in `slots[..count]` (at most 8) from their hidden
    /// activations in `acts`: output k = b2_k + Σ_j h_kj·w2_kj in order j = 0..H (as
    /// `Mlp::forward`), one lane per slot. Each slot's products are whole vectors over
    /// j; transposed 8 × 8 they become one vector over the slots per j, so the slots'
    /// add chains are H vector additions instead of H scalar ones per slot. Always 8
    /// lanes (the ones past `count` repeat a slot and are dropped): no branches.
    #[inline(always)]
    fn outputs8(&self, slots: &[usize], acts: &mut Acts<H>) {
        let count = slots.len().min(8);
        let mut lanes = [slots[0]; 8];
        lanes[..count].copy_from_slice(&slots[..count]);
        let mut b2 = [0.0f32; 8];
        let mut hs = [&acts.hidden[0]; 8];
        let mut ws = [&self.w2[0]; 8];
        for k in 0..8 {
            b2[k] = self.b2[lanes[k]];
            hs[k] = &acts.hidden[lanes[k]];
            ws[k] = &self.w2[lanes[k]];
        }
        let mut acc = F8::load(&b2);
        for j0 in (0..H).step_by(8) {
            let mut rows = [F8::splat(0.0); 8];
            for k in 0..8 {
                rows[k] = products8(&hs[k][j0..], &ws[k][j0..]);
            }
            // Only the real units of a short last run (H = 12) are added.
            for p in &transpose8(rows)[..(H - j0).min(8)] {
                acc = acc.add(*p);
            }
        }
        let mut out = [0.0f32; 8];
        acc.store(&mut out);
        for k in 0..count {
            acts.output[lanes[k]] = out[k];
        }
    }

    /// One slot at `x`, in the order of `Mlp::forward`.
    #[cfg(test)]
    pub fn forward_net(&self, slot: usize, x: &Percept, acts: &mut Acts<H>) {
        self.forward_nets(bit(slot), x, acts);
    }

    /// One SGD step of slot `slot` on ½(y − target)² at `x`, given its activations there
    /// under the current weights; the same arithmetic as `Mlp::train_with`. The hidden
    /// deltas are kept negated, −δ_j = (−step)·w2_j·h_j·(1 − h_j), so that each weight's
    /// w − δ·x becomes w + (−δ)·x: the same bits (IEEE subtraction is the addition of the
    /// negated operand, and a product's rounding is symmetric in sign), but an addition
    /// can take the weight straight from memory.
    pub fn train(&mut self, slot: usize, x: &Percept, acts: &Acts<H>, target: f32, rate: f32) {
        let hidden = &acts.hidden[slot];
        let step = rate * (acts.output[slot] - target);
        let w2 = &mut self.w2[slot];
        let neg_step = -step;
        let mut neg_delta = [0.0f32; H];
        for ((d, &w), &h) in neg_delta.iter_mut().zip(w2.iter()).zip(hidden) {
            *d = neg_step * w * h * (1.0 - h);
        }
        for (w, &h) in w2.iter_mut().zip(hidden) {
            *w -= step * h;
        }
        self.b2[slot] -= step;
        add_outer::<H, H>(&mut self.w1, slot * H, &neg_delta, x);
        for (b, &d) in self.b1[slot].iter_mut().zip(&neg_delta) {
            *b += d;
        }
    }
}

/// The stacked first-layer matrix: w1[c] is input c's column over all 12·H rows.
type W1<const H: usize> = [[[f32; H]; SLOTS]; PERCEPT_LEN];

/// Rows off..off+N of the first layer before the sigmoid: b + Σ_c w1[c]·x[c], one multiply
/// and one add per input in order c = 0..24 (as `Mlp::forward`), N rows side by side in
/// registers: runs of 16 lanes, then 8, then single lanes.
#[inline(always)]
fn first_layer<const H: usize, const N: usize>(
    w1: &W1<H>,
    off: usize,
    b: &[f32],
    x: &Percept,
) -> [f32; N] {
    const { assert!(N <= BLOCK) };
    let n16 = N / 16;
    let at8 = 16 * n16;
    let has8 = N - at8 >= 8;
    let at1 = if has8 { at8 + 8 } else { at8 };
    let b = &b[..N];
    let mut a16 = [F16::splat(0.0); BLOCK / 16];
    for (k, a) in a16.iter_mut().enumerate().take(n16) {
        *a = F16::load(&b[16 * k..]);
    }
    let mut a8 = F8::splat(0.0);
    if has8 {
        a8 = F8::load(&b[at8..]);
    }
    let mut a1 = [0.0f32; 8];
    a1[..N - at1].copy_from_slice(&b[at1..]);
    for (column, &xc) in w1.iter().zip(x) {
        let col = &column.as_flattened()[off..off + N];
        let x16 = F16::splat(xc);
        for (k, a) in a16.iter_mut().enumerate().take(n16) {
            *a = a.add(F16::load(&col[16 * k..]).mul(x16));
        }
        if has8 {
            a8 = a8.add(F8::load(&col[at8..]).mul(F8::splat(xc)));
        }
        for (a, &w) in a1.iter_mut().zip(&col[at1..]) {
            *a += w * xc;
        }
    }
    let mut out = [0.0f32; N];
    for (k, a) in a16.iter().enumerate().take(n16) {
        a.store(&mut out[16 * k..]);
    }
    if has8 {
        a8.store(&mut out[at8..]);
    }
    out[at1..].copy_from_slice(&a1[..N - at1]);
    out
}

/// The first layer of the G slots in `slots` before the sigmoid: for each row b + Σ_c
/// w1[c]·x[c], one multiply and one add per input in order c = 0..24 (as
/// `Mlp::forward`), the rows of all G slots side by side: runs of 8 lanes, then single
/// lanes (H = 12).
#[inline(always)]
fn first_layer_group<const H: usize, const G: usize>(
    w1: &W1<H>,
    slots: [usize; G],
    b1: &[[f32; H]; SLOTS],
    x: &Percept,
) -> [[f32; H]; G] {
    const { assert!(H <= 8 * MAX_RUNS_8) };
    let n8 = H / 8;
    let at1 = 8 * n8;
    let mut a8 = [[F8::splat(0.0); MAX_RUNS_8]; G];
    let mut a1 = [[0.0f32; 8]; G];
    for ((a8, a1), &slot) in a8.iter_mut().zip(&mut a1).zip(&slots) {
        let b = &b1[slot];
        for (v, a) in a8.iter_mut().enumerate().take(n8) {
            *a = F8::load(&b[8 * v..]);
        }
        a1[..H - at1].copy_from_slice(&b[at1..]);
    }
    for (column, &xc) in w1.iter().zip(x) {
        let x8 = F8::splat(xc);
        for ((a8, a1), &slot) in a8.iter_mut().zip(&mut a1).zip(&slots) {
            let col = &column[slot];
            for (v, a) in a8.iter_mut().enumerate().take(n8) {
                *a = a.add(F8::load(&col[8 * v..]).mul(x8));
            }
            for (a, &w) in a1.iter_mut().zip(&col[at1..]) {
                *a += w * xc;
            }
        }
    }
    let mut out = [[0.0f32; H]; G];
    for ((o, a8), a1) in out.iter_mut().zip(&a8).zip(&a1) {
        for (v, a) in a8.iter().enumerate().take(n8) {
            a.store(&mut o[8 * v..]);
        }
        o[at1..].copy_from_slice(&a1[..H - at1]);
    }
    out
}

/// Runs of 8 rows in a slot of the largest hidden size (48).
const MAX_RUNS_8: usize = 6;

/// w1[c][off..off+N] += e·x[c] for every input c, where e = −δ (so the same bits as
/// `Mlp::train_with`'s w −= δ·x).
#[inline(always)]
fn add_outer<const H: usize, const N: usize>(
    w1: &mut W1<H>,
    off: usize,
    e: &[f32; N],
    x: &Percept,
) {
    const { assert!(N <= BLOCK) };
    let n16 = N / 16;
    let at8 = 16 * n16;
    let has8 = N - at8 >= 8;
    let at1 = if has8 { at8 + 8 } else { at8 };
    let mut e16 = [F16::splat(0.0); BLOCK / 16];
    for (k, v) in e16.iter_mut().enumerate().take(n16) {
        *v = F16::load(&e[16 * k..]);
    }
    let e8 = if has8 {
        F8::load(&e[at8..])
    } else {
        F8::splat(0.0)
    };
    for (column, &xc) in w1.iter_mut().zip(x) {
        let col = &mut column.as_flattened_mut()[off..off + N];
        let x16 = F16::splat(xc);
        for (k, v) in e16.iter().enumerate().take(n16) {
            let w = F16::load(&col[16 * k..]);
            v.mul(x16).add(w).store(&mut col[16 * k..]);
        }
        if has8 {
            let w = F8::load(&col[at8..]);
            e8.mul(F8::splat(xc)).add(w).store(&mut col[at8..]);
        }
        for (w, &ev) in col[at1..].iter_mut().zip(&e[at1..]) {
            *w += ev * xc;
        }
    }
}

/// h[j]·w[j] for the first 8 units (fewer at the end of a slot: the missing lanes are 0).
#[inline(always)]
fn products8(h: &[f32], w: &[f32]) -> F8 {
    if h.len() >= 8 {
        F8::load(h).mul(F8::load(w))
    } else {
        let mut hp = [0.0f32; 8];
        let mut wp = [0.0f32; 8];
        hp[..h.len()].copy_from_slice(h);
        wp[..h.len()].copy_from_slice(&w[..h.len()]);
        F8::load(&hp).mul(F8::load(&wp))
    }
}

#[inline(always)]
fn sigmoid_into<const N: usize>(a: &[f32; N], out: &mut [f32]) {
    for (o, &a) in out[..N].iter_mut().zip(a) {
        *o = sigmoid(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mlp::Input;
    use rand::Rng;
    use rand_pcg::Pcg64Mcg;

    fn nets<const H: usize>(rng: &mut Pcg64Mcg, count: usize, range: f32) -> Vec<Mlp<H>> {
        (0..count).map(|_| Mlp::random(rng, range)).collect()
    }

    fn percept(rng: &mut Pcg64Mcg) -> Percept {
        // Mostly in [0, 1] like real percepts, with exact zeros and ones among them.
        std::array::from_fn(|_| match rng.random_range(0..8) {
            0 => 0.0,
            1 => 1.0,
            _ => rng.random_range(-0.5..1.5),
        })
    }

    fn same_bits(a: f32, b: f32) -> bool {
        a.to_bits() == b.to_bits()
    }

    fn check_forward<const H: usize>(seed: u128, count: usize) {
        let mut rng = Pcg64Mcg::new(seed);
        for round in 0..50 {
            // Large weights too, so sigmoids saturate and the clamp of exp is exercised.
            let range = [0.1, 0.5, 3.0, 20.0][round % 4];
            let mlps = nets::<H>(&mut rng, count, range);
            let stack = StackedNets::new(&mlps);
            let x = percept(&mut rng);
            let mut all = Acts::<H>::default();
            stack.forward_all(&x, &mut all);
            let mut each = Acts::<H>::default();
            stack.forward_nets(stack.all(), &x, &mut each);
            // A random subset too (groups of three and tails of one and two slots):
            // its slots as above, the others left alone.
            let subset: Nets = rng.random::<u16>() & stack.all();
            let mut some = Acts::<H>::default();
            stack.forward_nets(subset, &x, &mut some);
            for slot in 0..SLOTS {
                let want = if subset & bit(slot) != 0 {
                    each.output[slot]
                } else {
                    0.0
                };
                assert!(
                    same_bits(some.output[slot], want),
                    "H={H} subset slot {slot}"
                );
            }
            for (slot, mlp) in mlps.iter().enumerate() {
                let want = mlp.forward(&Input::from_column_slice(&x));
                for j in 0..H {
                    assert!(
                        same_bits(all.hidden[slot][j], want.hidden[j]),
                        "H={H} slot {slot} h{j}"
                    );
                    assert!(same_bits(each.hidden[slot][j], want.hidden[j]));
                }
                assert!(
                    same_bits(all.output[slot], want.output),
                    "H={H} slot {slot}: {} vs {}",
                    all.output[slot],
                    want.output
                );
                assert!(same_bits(each.output[slot], want.output));
            }
        }
    }

    #[test]
    fn stacked_forward_equals_each_network_bit_for_bit() {
        for count in [SLOTS - 1, SLOTS] {
            check_forward::<8>(1, count);
            check_forward::<12>(2, count);
            check_forward::<16>(3, count);
            check_forward::<24>(4, count);
            check_forward::<32>(5, count);
            check_forward::<48>(6, count);
        }
    }

    #[test]
    fn training_a_slot_equals_training_its_network_and_touches_nothing_else() {
        let mut rng = Pcg64Mcg::new(9);
        let mut mlps = nets::<24>(&mut rng, SLOTS, 0.5);
        let mut stack = StackedNets::new(&mlps);
        for round in 0..200 {
            let x = percept(&mut rng);
            let mut acts = Acts::default();
            stack.forward_all(&x, &mut acts);
            let trained: Nets = rng.random::<u16>() & stack.all();
            let target = rng.random_range(-10.0..10.0);
            let rate = [0.1, 0.01, 0.5][round % 3];
            let before = stack.clone();
            for (slot, mlp) in mlps.iter_mut().enumerate() {
                if trained & bit(slot) != 0 {
                    stack.train(slot, &x, &acts, target, rate);
                    mlp.train(&Input::from_column_slice(&x), target, rate);
                }
            }
            for (slot, mlp) in mlps.iter().enumerate() {
                assert_eq!(stack.net(slot), *mlp, "round {round} slot {slot}");
                if trained & bit(slot) == 0 {
                    assert_eq!(
                        stack.net(slot),
                        before.net(slot),
                        "untrained slot {slot} moved"
                    );
                }
            }
        }
    }

    #[test]
    fn unused_r_slot_stays_zero() {
        let mut rng = Pcg64Mcg::new(11);
        let stack = StackedNets::new(&nets::<24>(&mut rng, SLOTS - 1, 0.5));
        assert!(!stack.has_r());
        assert_eq!(stack.all().count_ones() as usize, SLOTS - 1);
        assert_eq!(stack.net(R), Mlp::random(&mut rng, 0.0));
    }
}
