//! SPEC §2 "Per step" in the order it runs: select (Boltzmann over Q_a + N_a), then,
//! after the world answered, social reward (§3), target, train, compensate, and the
//! social model R. One agent per run; it keeps learning through all trials.

use crate::mlp::{Activation, Input, Mlp};
use crate::schedule::{Schedule, SocialPhase};
use affectrl_shared::config::{ActionTarget, Compensation, Config, LearnedRewardWhere, NegationTarget, Setting};
use affectrl_shared::messages::{Expression, Percept};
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
    /// Learn from one step (SPEC §2 steps 1-5).
    fn learn(&mut self, exp: &Experience) -> StepReport;
    /// Action probabilities at s under the current β (for analysis and tests).
    fn probabilities(&self, s: &Percept) -> [f32; ACTIONS];
    /// (V(s), Q_a(s), N_a(s), R(s)) for inspection.
    fn values(&self, s: &Percept) -> NetValues;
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

/// The agent with H hidden units per network.
pub struct Agent<const H: usize> {
    v: Mlp<H>,
    q: [Mlp<H>; ACTIONS],
    n: [Mlp<H>; ACTIONS],
    r: Option<Mlp<H>>,
    params: Params,
    schedule: Schedule,
    rng: Pcg64Mcg,
    trial: u32,
    beta: f32,
    rate: f32,
    phase: SocialPhase,
    /// Activations of Q_a and N_a at the last selected state, under the current weights.
    selected: Option<SelectionCache<H>>,
}

#[derive(Clone, Copy)]
struct SelectionCache<const H: usize> {
    s: Percept,
    q: [Activation<H>; ACTIONS],
    n: [Activation<H>; ACTIONS],
}

fn input(p: &Percept) -> Input {
    Input::from_column_slice(p)
}

impl<const H: usize> Agent<H> {
    /// A fresh agent for run `run` of an experiment with base seed `seed`: networks are
    /// drawn in the order V, Q_0..4, N_0..4, then R (setting c only).
    pub fn new(config: &Config, setting: Setting, seed: u64, run: u32) -> Agent<H> {
        let mut rng = Pcg64Mcg::new(run_seed(seed, run, Stream::Agent));
        let a = &config.agent;
        let range = a.init_range;
        let v = Mlp::random(&mut rng, range);
        let mut q: [Mlp<H>; ACTIONS] = std::array::from_fn(|_| Mlp::random(&mut rng, range));
        for net in &mut q {
            net.shift_output(a.action_init_bias);
        }
        let n = std::array::from_fn(|_| Mlp::random(&mut rng, range));
        let schedule = Schedule::new(config, setting);
        let r = schedule
            .learns_social_model()
            .then(|| Mlp::random(&mut rng, range));
        Agent {
            v,
            q,
            n,
            r,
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
            selected: None,
        }
    }

    fn negation_used(&self) -> bool {
        self.params.negation != NegationTarget::Off
    }

    fn scores(&self, q: &[Activation<H>; ACTIONS], n: &[Activation<H>; ACTIONS]) -> [f32; ACTIONS] {
        let with_n = self.negation_used();
        std::array::from_fn(|a| q[a].output + if with_n { n[a].output } else { 0.0 })
    }

    fn activations(&self, s: &Input) -> ([Activation<H>; ACTIONS], [Activation<H>; ACTIONS]) {
        let q = std::array::from_fn(|a| self.q[a].forward(s));
        let n = if self.negation_used() {
            std::array::from_fn(|a| self.n[a].forward(s))
        } else {
            [Activation::default(); ACTIONS]
        };
        (q, n)
    }

    /// Boltzmann probabilities exp(β·score_a) / Σ_b exp(β·score_b), max subtracted.
    fn boltzmann(beta: f32, scores: &[f32; ACTIONS]) -> [f32; ACTIONS] {
        let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let e: [f32; ACTIONS] = std::array::from_fn(|a| (beta * (scores[a] - max)).exp());
        let sum: f32 = e.iter().sum();
        std::array::from_fn(|a| e[a] / sum)
    }

    /// r_social of SPEC §3 and the R training target, if any, for one step.
    fn social(&self, exp: &Experience, s_next: &Input) -> (StepReport, Option<f32>) {
        let mut report = StepReport::default();
        match (self.phase, exp.judgement) {
            (_, Judgement::NotJudged) | (SocialPhase::Off, _) => {
                if let (SocialPhase::Learned(LearnedRewardWhere::Everywhere), Some(r)) =
                    (self.phase, &self.r)
                {
                    report.social_reward = r.output(s_next);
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
                if let Some(r) = &self.r {
                    report.social_reward = r.output(s_next);
                    report.social_given = true;
                }
                (report, None)
            }
        }
    }
}

impl<const H: usize> Learner for Agent<H> {
    fn begin_trial(&mut self, trial: u32) {
        self.trial = trial;
        self.beta = self.schedule.beta(trial);
        self.rate = self.schedule.learning_rate(trial);
        self.phase = self.schedule.phase(trial);
    }

    fn select(&mut self, s: &Percept) -> Action {
        let x = input(s);
        let (q, n) = self.activations(&x);
        let p = Self::boltzmann(self.beta, &self.scores(&q, &n));
        self.selected = Some(SelectionCache { s: *s, q, n });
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
        let s = input(exp.s);
        let s_next = input(exp.s_next);
        let a = exp.action.index();
        let (q_s, n_s) = match self.selected.take() {
            Some(cache) if cache.s == *exp.s => (cache.q, cache.n),
            _ => self.activations(&s),
        };
        let with_n = self.negation_used();

        // §3: the reward is r_env + r_social.
        let (report, r_target) = self.social(exp, &s_next);
        let r = exp.env_reward + report.social_reward;

        // 1. V' = V(s') before any update; 0 at food.
        // V(s') as it is, kept for the compensation (which may run on the food step).
        let v_next_raw = self.v.output(&s_next);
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
            let q_next = self.q[a].output(&s_next);
            let n_next: [f32; ACTIONS] = std::array::from_fn(|b| {
                if with_n && b != a {
                    self.n[b].output(&s_next)
                } else {
                    0.0
                }
            });
            (q_next, n_next)
        } else {
            (0.0, [0.0; ACTIONS])
        };

        // 3. Train V and Q_a on (s, T), every N_b (b ≠ a) on (s, ±T).
        let v_s = self.v.forward(&s);
        let negation_target = match self.params.negation {
            NegationTarget::Minus => -target,
            NegationTarget::Plus => target,
            NegationTarget::MinusAdvantage => -(target - v_s.output),
            NegationTarget::Off => 0.0,
        };
        let action_target = match self.params.action_target {
            ActionTarget::Value => target,
            ActionTarget::Advantage => target - v_s.output,
        };
        let rate = self.rate;
        self.v.train_with(&s, &v_s, target, rate);
        self.q[a].train_with(&s, &q_s[a], action_target, rate);
        if with_n {
            for b in (0..ACTIONS).filter(|&b| b != a) {
                self.n[b].train_with(&s, &n_s[b], negation_target, rate);
            }
        }

        // 4. Forward-propagation compensation: train each of them on (s', its old output).
        if compensate {
            self.v.train(&s_next, v_next_raw, rate);
            self.q[a].train(&s_next, q_next, rate);
            if with_n {
                for b in (0..ACTIONS).filter(|&b| b != a) {
                    self.n[b].train(&s_next, n_next[b], rate);
                }
            }
        }

        // 5. Setting c, critical period, judged steps: train R on (s', r_human).
        if let (Some(target), Some(r_net)) = (r_target, self.r.as_mut()) {
            r_net.train(&s_next, target, rate);
        }
        report
    }

    fn probabilities(&self, s: &Percept) -> [f32; ACTIONS] {
        let (q, n) = self.activations(&input(s));
        Self::boltzmann(self.beta, &self.scores(&q, &n))
    }

    fn values(&self, s: &Percept) -> NetValues {
        let x = input(s);
        NetValues {
            v: self.v.output(&x),
            q: std::array::from_fn(|a| self.q[a].output(&x)),
            n: std::array::from_fn(|a| self.n[a].output(&x)),
            r: self.r.as_ref().map(|r| r.output(&x)),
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
        // 24 is the spec's size; validation rejects anything outside the list.
        _ => Box::new(Agent::<24>::new(config, setting, seed, run)),
    }
}
