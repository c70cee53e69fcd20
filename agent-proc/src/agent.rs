//! docs/model.md §7 in the order it runs: select (Boltzmann over Q_a + N_a), then,
//! after the world answered, social reward (§3), target, train, compensate, and the
//! social model R. One agent per run; it keeps learning through all trials.

use crate::mlp::Mlp;
use crate::schedule::{Schedule, SocialPhase};
use crate::stacked_nets::{bit, n, q, Acts, Nets, StackedNets, R, SLOTS, V};
use affectrl_shared::config::{
    ActionTarget, Compensation, Config, LearnedRewardWhere, NegationTarget, Setting,
};
use affectrl_shared::expf::exp_lanes;
use affectrl_shared::messages::{Expression, Percept, PERCEPT_LEN};
use affectrl_shared::seed::{run_seed, Stream};
use affectrl_shared::{Action, ACTIONS};
use rand::Rng;
use rand_pcg::Pcg64Mcg;

/// What the affect source said of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Judgement {
    /// The source does not judge this step.
    NotJudged,
    /// The dominant expression of the sample judging this step.
    Expressed(Expression),
    /// The step should have been judged but no sample arrived (counted, neutral).
    Missing,
}

/// One step's experience, as the world reported it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Experience<'a> {
    pub s: &'a Percept,
    pub action: Action,
    pub env_reward: f32,
    pub s_next: &'a Percept,
    /// s' ends the trial at food.
    pub food: bool,
    pub judgement: Judgement,
}

/// What the social side of a step did (for the trial records).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    /// r_social added to the environment reward.
    pub social_reward: f32,
    /// A social reward (given or learned) was applied on this step.
    pub social_given: bool,
    /// A judgement was missing (counted as neutral).
    pub missing: bool,
}

/// The learner interface, independent of the hidden layer size.
pub trait Learner: Send {
    /// Set β and η for trial t (from 1).
    fn begin_trial(&mut self, trial: u32);
    /// Boltzmann selection at s.
    fn select(&mut self, s: &Percept) -> Action;
    /// Learn from one step (docs/model.md §7 steps 1-5).
    fn learn(&mut self, exp: &Experience) -> StepReport;
    /// Action probabilities at s under the current β (for analysis and tests).
    fn probabilities(&self, s: &Percept) -> [f32; ACTIONS];
    /// A copy of this learner, at the same point of its run, that goes on with
    /// `setting`'s schedule of `config`: the same networks, caches and random numbers.
    /// It plays what a learner of `setting` would have played only if the two
    /// schedules agreed in every trial so far ([`Schedule::shared_trials`]).
    fn fork(&self, config: &Config, setting: Setting) -> Box<dyn Learner>;
    /// (V(s), Q_a(s), N_a(s), R(s)) for inspection.
    fn values(&self, s: &Percept) -> NetValues;
    /// This learner's state between two trials, as bytes for a checkpoint: the
    /// networks, the random generator and the trial number. The caches are left out:
    /// they only spare passes whose results are bit-identical
    /// (`stacked_nets`), and the next trial begins at another state.
    fn save(&self, out: &mut Vec<u8>);
    /// Put back a state [`Learner::save`] wrote, into a learner made for the same
    /// config, setting and run; what does not fit is an error naming what.
    fn restore(&mut self, bytes: &[u8]) -> Result<(), String>;

    /// Whether some network's output at s is no longer a finite number (the learning
    /// rate was too high for the targets): checked once per trial, not per step.
    fn diverged(&self, s: &Percept) -> bool {
        let v = self.values(s);
        !(v.v.is_finite()
            && v.q.iter().chain(&v.n).all(|x| x.is_finite())
            && v.r.is_none_or(f32::is_finite))
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetValues {
    pub v: f32,
    pub q: [f32; ACTIONS],
    pub n: [f32; ACTIONS],
    pub r: Option<f32>,
}

/// The numbers of the agent config the hot path needs.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Params {
    gamma: f32,
    action_target: ActionTarget,
    negation: NegationTarget,
    compensation: Compensation,
    compensate_food_step: bool,
}

/// The agent with H hidden units per network. On cache lines of its own: its random
/// state and output biases change every step, and a learner forked by one thread and
/// played by another must share no line with what the first goes on writing.
#[derive(Clone)]
#[repr(align(64))]
pub struct Agent<const H: usize> {
    /// V, Q_0..4, N_0..4 and R (setting c only), stacked (see `stacked_nets`).
    nets: StackedNets<H>,
    params: Params,
    schedule: Schedule,
    rng: Pcg64Mcg,
    trial: u32,
    beta: f32,
    rate: f32,
    phase: SocialPhase,
    /// Activations at the current state: the last selected one, or the last s' (which is
    /// the next step's s, where networks a step did not train need no new pass).
    cur: Box<Cache<H>>,
    /// Scratch for s' while learning; swapped with `cur` at the end of a step.
    next: Box<Cache<H>>,
}

/// Activations of some slots at one state, valid while those slots' weights have not
/// changed since they were computed.
#[derive(Clone, Default)]
struct Cache<const H: usize> {
    /// The state, bit for bit.
    s: [u32; PERCEPT_LEN],
    acts: Acts<H>,
    valid: Nets,
}

impl<const H: usize> Cache<H> {
    /// Make the activations of `need` at `s` valid, computing only what is missing: all
    /// slots in one stacked pass when most are missing, else each on its own rows.
    fn ensure(&mut self, nets: &StackedNets<H>, s: &Percept, need: Nets) {
        let bits = s.map(f32::to_bits);
        if self.s != bits {
            self.s = bits;
            self.valid = 0;
        }
        let missing = need & !self.valid;
        if missing == 0 {
            return;
        }
        // A stacked pass costs about as much as 9 single ones (12 slots at 3/4 the
        // instructions each).
        if missing.count_ones() > 8 {
            nets.forward_all(s, &mut self.acts);
            self.valid = nets.all();
        } else {
            nets.forward_nets(missing, s, &mut self.acts);
            self.valid |= missing;
        }
    }
}

impl<const H: usize> Agent<H> {
    /// A fresh agent for run `run` of an experiment with base seed `seed`: networks are
    /// drawn in the order V, Q_0..4, N_0..4, then R (setting c only).
    pub fn new(config: &Config, setting: Setting, seed: u64, run: u32) -> Agent<H> {
        let mut rng = Pcg64Mcg::new(run_seed(seed, run, Stream::Agent));
        let a = &config.agent;
        let range = a.init_range;
        let mut mlps: Vec<Mlp<H>> = Vec::with_capacity(SLOTS);
        mlps.push(Mlp::random(&mut rng, range));
        for _ in 0..ACTIONS {
            let mut q = Mlp::random(&mut rng, range);
            q.shift_output(a.action_init_bias);
            mlps.push(q);
        }
        for _ in 0..ACTIONS {
            mlps.push(Mlp::random(&mut rng, range));
        }
        let schedule = Schedule::new(config, setting);
        if schedule.learns_social_model() {
            mlps.push(Mlp::random(&mut rng, range));
        }
        Agent {
            nets: StackedNets::new(&mlps),
            params: Params {
                gamma: a.gamma,
                action_target: a.action_target,
                negation: a.negation_target,
                compensation: a.compensation,
                compensate_food_step: a.compensate_food_step,
            },
            schedule,
            rng,
            trial: 0,
            beta: 0.0,
            rate: 0.0,
            phase: SocialPhase::Off,
            cur: Box::default(),
            next: Box::default(),
        }
    }

    fn negation_used(&self) -> bool {
        self.params.negation != NegationTarget::Off
    }

    /// The slots selection reads: every Q_a, and N_a when negation is used.
    fn selection_nets(&self) -> Nets {
        let q: Nets = (0..ACTIONS).map(|a| bit(q(a))).sum();
        let n: Nets = (0..ACTIONS).map(|a| bit(n(a))).sum();
        if self.negation_used() {
            q | n
        } else {
            q
        }
    }

    fn scores(&self, acts: &Acts<H>) -> [f32; ACTIONS] {
        let with_n = self.negation_used();
        std::array::from_fn(|a| acts.output[q(a)] + if with_n { acts.output[n(a)] } else { 0.0 })
    }

    /// Every slot at `s`, without touching the caches (for the `&self` queries).
    fn evaluate(&self, s: &Percept) -> Acts<H> {
        let mut acts = Acts::default();
        self.nets.forward_all(s, &mut acts);
        acts
    }

    /// Boltzmann probabilities exp(β·score_a) / Σ_b exp(β·score_b), max subtracted.
    fn boltzmann(beta: f32, scores: &[f32; ACTIONS]) -> [f32; ACTIONS] {
        let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let e: [f32; ACTIONS] = exp_lanes(std::array::from_fn(|a| beta * (scores[a] - max)));
        let sum: f32 = e.iter().sum();
        std::array::from_fn(|a| e[a] / sum)
    }

    /// r_social of docs/model.md §9 and the R training target, if any, for one step; `r_next` is
    /// R(s') when there is an R.
    fn social(&self, exp: &Experience, r_next: Option<f32>) -> (StepReport, Option<f32>) {
        let mut report = StepReport::default();
        match (self.phase, exp.judgement) {
            (_, Judgement::NotJudged) | (SocialPhase::Off, _) => {
                if let (SocialPhase::Learned(LearnedRewardWhere::Everywhere), Some(r)) =
                    (self.phase, r_next)
                {
                    report.social_reward = r;
                    report.social_given = true;
                }
                (report, None)
            }
            (SocialPhase::Critical { .. }, Judgement::Missing) => {
                report.missing = true;
                (report, None)
            }
            (SocialPhase::Critical { magnitude, learn }, Judgement::Expressed(e)) => {
                let r_human = match e {
                    Expression::Happy => magnitude,
                    Expression::Fear => -magnitude,
                    _ => 0.0,
                };
                report.social_reward = r_human;
                report.social_given = true;
                (report, learn.then_some(r_human))
            }
            (SocialPhase::Learned(_), _) => {
                if let Some(r) = r_next {
                    report.social_reward = r;
                    report.social_given = true;
                }
                (report, None)
            }
        }
    }

    /// One SGD step of one slot at `s` outside `learn` (tests), keeping the caches honest.
    #[cfg(test)]
    fn train_slot(&mut self, slot: usize, s: &Percept, target: f32, rate: f32) {
        let mut acts = Acts::default();
        self.nets.forward_net(slot, s, &mut acts);
        self.nets.train(slot, s, &acts, target, rate);
        self.cur.valid &= !bit(slot);
        self.next.valid &= !bit(slot);
    }
}

impl<const H: usize> Learner for Agent<H> {
    fn save(&self, out: &mut Vec<u8>) {
        let rng = serde_json::to_vec(&self.rng).expect("the random generator serialises");
        // One allocation of the whole state, not a chain of doublings per checkpoint.
        out.reserve(16 + rng.len() + 4 * self.nets.params().count());
        for n in [
            H as u32,
            self.nets.used() as u32,
            self.trial,
            rng.len() as u32,
        ] {
            out.extend_from_slice(&n.to_le_bytes());
        }
        out.extend_from_slice(&rng);
        for w in self.nets.params() {
            out.extend_from_slice(&w.to_le_bytes());
        }
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<(), String> {
        let word = |i: usize| {
            bytes
                .get(4 * i..4 * i + 4)
                .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")))
                .ok_or("the learner's state is cut short")
        };
        let (hidden, used, trial, rng_len) = (word(0)?, word(1)?, word(2)?, word(3)? as usize);
        if hidden as usize != H || used as usize != self.nets.used() {
            return Err(format!(
                "the learner's state has {used} networks of {hidden} hidden units, this config {} of {H}",
                self.nets.used()
            ));
        }
        let rest = &bytes[16..];
        let (rng, weights) = rest
            .split_at_checked(rng_len)
            .ok_or("the learner's state is cut short")?;
        let rng: Pcg64Mcg = serde_json::from_slice(rng)
            .map_err(|e| format!("the learner's random generator does not read back: {e}"))?;
        let count = self.nets.params().count();
        if weights.len() != 4 * count {
            return Err(format!(
                "the learner's state has {} bytes of weights, this config {}",
                weights.len(),
                4 * count
            ));
        }
        for (w, b) in self.nets.params_mut().zip(weights.chunks_exact(4)) {
            *w = f32::from_le_bytes(b.try_into().expect("4 bytes"));
        }
        self.rng = rng;
        self.trial = trial;
        *self.cur = Cache::default();
        *self.next = Cache::default();
        Ok(())
    }

    fn begin_trial(&mut self, trial: u32) {
        self.trial = trial;
        self.beta = self.schedule.beta(trial);
        self.rate = self.schedule.learning_rate(trial);
        self.phase = self.schedule.phase(trial);
    }

    fn select(&mut self, s: &Percept) -> Action {
        // V(s) too: learn needs it, and it is cheapest in the same pass.
        let need = self.selection_nets() | bit(V);
        self.cur.ensure(&self.nets, s, need);
        let p = Self::boltzmann(self.beta, &self.scores(&self.cur.acts));
        let u: f32 = self.rng.random();
        let mut acc = 0.0;
        for (a, &pa) in p.iter().enumerate() {
            acc += pa;
            if u < acc {
                return Action::ALL[a];
            }
        }
        // Rounding left u above the last partial sum: the last action with p > 0.
        let last = p.iter().rposition(|&pa| pa > 0.0).unwrap_or(ACTIONS - 1);
        Action::ALL[last]
    }

    fn learn(&mut self, exp: &Experience) -> StepReport {
        let (s, s_next) = (exp.s, exp.s_next);
        let a = exp.action.index();
        let with_n = self.negation_used();
        // The slots trained on (s, ·) and compensated on s': V, Q_a, every N_b (b ≠ a).
        let others: Nets = (0..ACTIONS).filter(|&b| b != a).map(|b| bit(n(b))).sum();
        let trained = bit(V) | bit(q(a)) | if with_n { others } else { 0 };
        self.cur.ensure(&self.nets, s, trained);
        // Every slot at s' before any update, in one stacked pass: V', the compensation
        // targets, R(s'), and the Q_b / N_a the next selection at s' reuses.
        self.next.ensure(&self.nets, s_next, self.nets.all());

        // §3: the reward is r_env + r_social.
        let has_r = self.nets.has_r();
        let (report, r_target) = self.social(exp, has_r.then(|| self.next.acts.output[R]));
        let r = exp.env_reward + report.social_reward;

        // 1. V' = V(s') before any update; 0 at food.
        // V(s') as it is, kept for the compensation (which may run on the food step).
        let v_next_raw = self.next.acts.output[V];
        let v_next = if exp.food { 0.0 } else { v_next_raw };

        // 2. Topped target T = clamp(r + γV', min(r, V'), max(r, V')); T = r at food.
        let target = if exp.food {
            r
        } else {
            (r + self.params.gamma * v_next).clamp(r.min(v_next), r.max(v_next))
        };

        // 4 (prepare). Outputs on s' before training, to be restored after it.
        let compensate = (!exp.food || self.params.compensate_food_step)
            && match self.params.compensation {
                Compensation::Always => true,
                Compensation::SkipIfUnchanged => exp.s != exp.s_next,
                Compensation::Off => false,
            };
        let (q_next, n_next) = if compensate {
            let q_next = self.next.acts.output[q(a)];
            let n_next: [f32; ACTIONS] = std::array::from_fn(|b| {
                if with_n && b != a {
                    self.next.acts.output[n(b)]
                } else {
                    0.0
                }
            });
            (q_next, n_next)
        } else {
            (0.0, [0.0; ACTIONS])
        };

        // 3. Train V and Q_a on (s, T), every N_b (b ≠ a) on (s, ±T).
        let v_s = self.cur.acts.output[V];
        let negation_target = match self.params.negation {
            NegationTarget::Minus => -target,
            NegationTarget::Plus => target,
            NegationTarget::MinusAdvantage => -(target - v_s),
            NegationTarget::Off => 0.0,
        };
        let action_target = match self.params.action_target {
            ActionTarget::Value => target,
            ActionTarget::Advantage => target - v_s,
        };
        let rate = self.rate;
        let at_s = &self.cur.acts;
        self.nets.train(V, s, at_s, target, rate);
        self.nets.train(q(a), s, at_s, action_target, rate);
        if with_n {
            for b in (0..ACTIONS).filter(|&b| b != a) {
                self.nets.train(n(b), s, at_s, negation_target, rate);
            }
        }
        self.cur.valid &= !trained;
        self.next.valid &= !trained;

        // 4. Forward-propagation compensation: train each of them on (s', its old output),
        // from their activations at s' under the weights just updated.
        if compensate {
            self.nets.forward_nets(trained, s_next, &mut self.next.acts);
            let at_next = &self.next.acts;
            self.nets.train(V, s_next, at_next, v_next_raw, rate);
            self.nets.train(q(a), s_next, at_next, q_next, rate);
            if with_n {
                for b in (0..ACTIONS).filter(|&b| b != a) {
                    self.nets.train(n(b), s_next, at_next, n_next[b], rate);
                }
            }
        }

        // 5. Setting c, critical period, judged steps: train R on (s', r_human). R is
        // untouched so far, so its activations at s' are still those of the pass above.
        if let (Some(target), true) = (r_target, has_r) {
            self.nets.train(R, s_next, &self.next.acts, target, rate);
            self.cur.valid &= !bit(R);
            self.next.valid &= !bit(R);
        }

        // s' is the next step's s: keep what is still valid there (the boxes swap, not
        // the 1.2 kB of activations in them).
        std::mem::swap(&mut self.cur, &mut self.next);
        report
    }

    fn fork(&self, config: &Config, setting: Setting) -> Box<dyn Learner> {
        let mut copy = self.clone();
        copy.schedule = Schedule::new(config, setting);
        Box::new(copy)
    }

    fn probabilities(&self, s: &Percept) -> [f32; ACTIONS] {
        Self::boltzmann(self.beta, &self.scores(&self.evaluate(s)))
    }

    fn values(&self, s: &Percept) -> NetValues {
        let acts = self.evaluate(s);
        NetValues {
            v: acts.output[V],
            q: std::array::from_fn(|a| acts.output[q(a)]),
            n: std::array::from_fn(|a| acts.output[n(a)]),
            r: self.nets.has_r().then_some(acts.output[R]),
        }
    }
}

/// A boxed learner with the hidden size of the config (one of 8, 12, 16, 24, 32, 48).
pub fn new_learner(config: &Config, setting: Setting, seed: u64, run: u32) -> Box<dyn Learner> {
    match config.agent.hidden {
        8 => Box::new(Agent::<8>::new(config, setting, seed, run)),
        12 => Box::new(Agent::<12>::new(config, setting, seed, run)),
        16 => Box::new(Agent::<16>::new(config, setting, seed, run)),
        32 => Box::new(Agent::<32>::new(config, setting, seed, run)),
        48 => Box::new(Agent::<48>::new(config, setting, seed, run)),
        // 24 is the chapter's size; validation rejects anything outside the list.
        _ => Box::new(Agent::<24>::new(config, setting, seed, run)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::config::Preset;

    fn literal() -> Config {
        Preset::ChapterLiteral.config()
    }

    fn percept(seed: f32) -> Percept {
        std::array::from_fn(|i| ((i as f32 * 0.37 + seed) % 1.0).abs())
    }

    fn agent(config: &Config, setting: Setting) -> Agent<24> {
        let mut a = Agent::<24>::new(config, setting, 7, 0);
        a.begin_trial(1);
        a
    }

    fn step<'a>(
        s: &'a Percept,
        action: Action,
        r: f32,
        s2: &'a Percept,
        food: bool,
    ) -> Experience<'a> {
        Experience {
            s,
            action,
            env_reward: r,
            s_next: s2,
            food,
            judgement: Judgement::NotJudged,
        }
    }

    #[test]
    fn boltzmann_probabilities_follow_the_formula() {
        let p = Agent::<24>::boltzmann(2.0, &[0.0, 1.0, 0.0, -1.0, 0.5]);
        let e: Vec<f64> = [0.0f64, 2.0, 0.0, -2.0, 1.0]
            .iter()
            .map(|x| x.exp())
            .collect();
        let sum: f64 = e.iter().sum();
        for a in 0..ACTIONS {
            assert!((f64::from(p[a]) - e[a] / sum).abs() < 1e-6);
        }
        // Stable for huge scores (the maximum is subtracted).
        let p = Agent::<24>::boltzmann(6.0, &[1e6, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(p[0], 1.0);
        assert!(p.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn selection_frequencies_match_the_probabilities() {
        let mut a = agent(&literal(), Setting::None);
        let s = percept(0.3);
        let p = a.probabilities(&s);
        let mut counts = [0u32; ACTIONS];
        for _ in 0..20_000 {
            counts[a.select(&s).index()] += 1;
        }
        for k in 0..ACTIONS {
            let f = f64::from(counts[k]) / 20_000.0;
            assert!(
                (f - f64::from(p[k])).abs() < 0.015,
                "action {k}: {f} vs {}",
                p[k]
            );
        }
    }

    #[test]
    fn topped_target_stays_between_reward_and_next_value() {
        // With γ = 1, r + V' = 12 exceeds max(r, V') = 10, so T must be clipped to 10:
        // V(s) trained from its small initial value toward T moves up by less than that.
        let mut c = literal();
        c.agent.gamma = 1.0;
        c.agent.compensation = Compensation::Off;
        let mut a = agent(&c, Setting::None);
        let (s, s2) = (percept(0.1), percept(0.6));
        for _ in 0..400 {
            // Keep V(s') pinned near 10 so the target is r + V' ≈ 12 before topping.
            a.train_slot(V, &s2, 10.0, 0.1);
            let _ = a.select(&s);
            a.learn(&step(&s, Action::Forward, 2.0, &s2, false));
        }
        let v = a.values(&s).v;
        assert!(v <= 10.05, "V(s) = {v} exceeds max(r, V')");
        assert!(v > 9.0, "V(s) = {v} should approach the topped target 10");
    }

    #[test]
    fn food_step_target_is_the_reward() {
        let mut c = literal();
        c.agent.compensation = Compensation::Off;
        let mut a = agent(&c, Setting::None);
        let (s, s2) = (percept(0.2), percept(0.9));
        for _ in 0..300 {
            let _ = a.select(&s);
            a.learn(&step(&s, Action::Left, 10.0, &s2, true));
        }
        assert!((a.values(&s).v - 10.0).abs() < 0.05);
        assert!((a.values(&s).q[Action::Left.index()] - 10.0).abs() < 0.05);
    }

    #[test]
    fn only_the_taken_action_and_other_negation_nets_train() {
        let mut a = agent(&literal(), Setting::None);
        let (s, s2) = (percept(0.4), percept(0.8));
        let before = a.values(&s);
        let _ = a.select(&s);
        a.learn(&step(&s, Action::Right, 10.0, &s2, true));
        let after = a.values(&s);
        let taken = Action::Right.index();
        for b in 0..ACTIONS {
            assert_eq!(b == taken, after.q[b] != before.q[b], "Q_{b}");
            assert_eq!(b != taken, after.n[b] != before.n[b], "N_{b}");
        }
        assert!(after.v > before.v);
        // Negation nets of the others move toward −T.
        assert!(after.n[0] < before.n[0]);
    }

    #[test]
    fn compensation_restores_outputs_on_the_next_state() {
        // Two identical-but-for-one-input states: training on s moves s' too, and the
        // compensation pulls s' back toward its old output.
        let run = |mode| {
            let mut c = literal();
            c.agent.compensation = mode;
            let mut a = agent(&c, Setting::None);
            let s = percept(0.5);
            let mut s2 = s;
            s2[3] = (s2[3] + 0.3) % 1.0;
            let before = a.values(&s2).q[0];
            let _ = a.select(&s);
            a.learn(&step(&s, Action::Forward, 5.0, &s2, false));
            let v_next = a.values(&s2);
            (before, v_next.q[0])
        };
        let (before, without) = run(Compensation::Off);
        let (before2, with) = run(Compensation::Always);
        assert_eq!(before, before2);
        assert!(
            (with - before).abs() < (without - before).abs() * 0.5,
            "{before} {without} {with}"
        );
    }

    #[test]
    fn skip_if_unchanged_does_not_undo_a_blocked_move() {
        let run = |mode| {
            let mut c = literal();
            c.agent.compensation = mode;
            c.world.step_reward = 0.0;
            let mut a = agent(&c, Setting::None);
            let s = percept(0.5);
            let before = a.values(&s).q[0];
            let _ = a.select(&s);
            // A blocked move: s' = s, and a negative reward to learn from.
            a.learn(&step(&s, Action::Forward, -1.0, &s, false));
            a.values(&s).q[0] - before
        };
        let always = run(Compensation::Always);
        let skip = run(Compensation::SkipIfUnchanged);
        assert!(skip < -0.1, "skip learns the penalty: {skip}");
        assert!(
            always.abs() < skip.abs() * 0.6,
            "always mostly undoes it: {always}"
        );
    }

    #[test]
    fn social_reward_in_critical_period_only() {
        let c = literal();
        let mut a = agent(&c, Setting::B);
        let (s, s2) = (percept(0.1), percept(0.2));
        let judged = |e| Experience {
            judgement: Judgement::Expressed(e),
            ..step(&s, Action::Forward, 0.0, &s2, false)
        };
        a.begin_trial(19);
        assert_eq!(a.learn(&judged(Expression::Happy)).social_reward, 0.0);
        a.begin_trial(20);
        let r = a.learn(&judged(Expression::Happy));
        assert_eq!((r.social_reward, r.social_given), (2.0, true));
        assert_eq!(a.learn(&judged(Expression::Fear)).social_reward, -2.0);
        assert_eq!(a.learn(&judged(Expression::Neutral)).social_reward, 0.0);
        let missing = a.learn(&Experience {
            judgement: Judgement::Missing,
            ..step(&s, Action::Forward, 0.0, &s2, false)
        });
        assert!(missing.missing && missing.social_reward == 0.0);
        a.begin_trial(26);
        assert_eq!(a.learn(&judged(Expression::Happy)).social_reward, 0.0);
    }

    #[test]
    fn setting_c_learns_r_and_uses_it_after_the_period() {
        let c = literal();
        let mut a = agent(&c, Setting::C);
        let (s, s2) = (percept(0.1), percept(0.2));
        let judged = Experience {
            judgement: Judgement::Expressed(Expression::Happy),
            ..step(&s, Action::Forward, 0.0, &s2, false)
        };
        a.begin_trial(29);
        for _ in 0..200 {
            a.learn(&judged);
        }
        let r = a.values(&s2).r.unwrap();
        assert!((r - 2.0).abs() < 0.05, "R(s') = {r}");
        a.begin_trial(46);
        let report = a.learn(&judged);
        assert!(report.social_given && (report.social_reward - r).abs() < 1e-6);
        // Not judged: no learned reward on that step (the default, docs/model.md §9: judged steps only).
        let plain = a.learn(&step(&s, Action::Forward, 0.0, &s2, false));
        assert!(!plain.social_given && plain.social_reward == 0.0);
        assert!(!Agent::<24>::new(&c, Setting::B, 7, 0).nets.has_r());
    }

    #[test]
    fn divergence_is_detected() {
        let mut c = literal();
        c.agent.learning_rate_start = 50.0;
        c.agent.compensation = Compensation::Off;
        let mut a = agent(&c, Setting::None);
        let (s, s2) = (percept(0.1), percept(0.7));
        assert!(!a.diverged(&s));
        for _ in 0..50 {
            let _ = a.select(&s);
            a.learn(&step(&s, Action::Forward, 10.0, &s2, true));
        }
        assert!(a.diverged(&s));
    }

    #[test]
    fn same_seed_same_agent_different_run_different_agent() {
        let c = literal();
        let s = percept(0.3);
        let a = Agent::<24>::new(&c, Setting::None, 1, 0).values(&s);
        let b = Agent::<24>::new(&c, Setting::None, 1, 0).values(&s);
        let d = Agent::<24>::new(&c, Setting::None, 1, 1).values(&s);
        assert_eq!(a, b);
        assert_ne!(a, d);
    }
}
