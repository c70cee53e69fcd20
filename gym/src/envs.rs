//! N worlds of one config, each with its own affect source and its own position in the
//! setting's schedule, stepped together: the core of the Gymnasium environments
//! (`affectrl_gym.GridWorldEnv` is one of them, `GridWorldVectorEnv` N). Pure Rust: the
//! Python module only borrows its arrays and hands them in ([`Batch`]).
//!
//! What one env is: a run of the chapter's experiment without the agent. Its episodes
//! are the run's trials (trial 1, 2, … from the last seeded reset); a step moves the
//! world; on a step that crosses the border of a social cell, in a social setting, the
//! env's affect source is shown the step exactly as the experiment loop shows it
//! (`agent_proc::ExperimentLoop`: the same `View`, in the same order, the same
//! sources), and what it read is reported with the social reward it is worth in the
//! setting's critical period (`r_human`). The world's reward is the reward; the social
//! part is the caller's to add (the chapter's agent adds it itself).
//!
//! Seeding: env k plays run `first_run + k` of an experiment with base seed `seed` (the
//! config's `experiment.seed` until a seeded reset): its source is opened as
//! `affectrl run --in-process --seed SEED` opens run k's, so the numbers are those runs'.
//! The world itself draws no random numbers.
//!
//! Autoreset (Gymnasium 1.x "next step"): an env whose episode ended is reset by the
//! next [`Envs::step`], which ignores its action and reports the reset (reward 0, not
//! terminated, not truncated). The per-step path allocates nothing.

use affect_proc::{AffectSource, FaceSet, LiveOptions, SourceOpener};
use affectrl_shared::config::{Config, ConfigError, Setting};
use affectrl_shared::messages::{Expression, PoseMsg, View, PERCEPT_LEN};
use affectrl_shared::source_spec::SourceSpec;
use affectrl_shared::Action;
use agent_proc::Schedule;
use std::sync::Arc;
use thiserror::Error;
use world_proc::World;

/// Expressions a source can report (the length of [`Batch::intensities`] rows).
pub const EXPRESSIONS: usize = Expression::COUNT;
/// `Batch::expression` of a step no source judged.
pub const NOT_JUDGED: i64 = -1;

/// Why the environments could not be made or stepped; one line naming what is wrong.
#[derive(Debug, Error)]
pub enum EnvError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Spec(#[from] affectrl_shared::source_spec::SpecError),
    #[error(transparent)]
    Open(#[from] affect_proc::source_opener::OpenError),
    #[error(
        "affect source {0:?} is a live source: it needs a person's pace, which only the process \
         trio gives (`affectrl run` without --in-process); use oracle, noisy-oracle, \
         replay:FILE or faces:DIR"
    )]
    Live(String),
    #[error(
        "affect source {0:?} needs its face set classified first (the Python package does this)"
    )]
    FacesUnclassified(String),
    #[error("action {action} of env {env} is not in 0..5")]
    Action { env: usize, action: i64 },
    #[error("{what} has {got} entries, not {want}")]
    Shape {
        what: &'static str,
        got: usize,
        want: usize,
    },
    #[error("env {0} was stepped before its first reset")]
    NotReset(usize),
    #[error("num_envs must be at least 1")]
    NoEnvs,
}

/// The arrays one call writes, one row per env (numpy arrays borrowed by the Python
/// module; every slice is `num_envs` long, times the row length).
pub struct Batch<'a> {
    /// (N, 24): the percept after the step (after an autoreset: the start percept).
    pub obs: &'a mut [f32],
    pub reward: &'a mut [f64],
    /// The step ended at food.
    pub terminated: &'a mut [bool],
    /// The step reached `world.max_steps` without food.
    pub truncated: &'a mut [bool],
    /// The social reward the read is worth: ±magnitude of the setting for a happy /
    /// fearful read in a critical-period trial, else 0.
    pub r_human: &'a mut [f64],
    /// The affect source judged the step.
    pub judged: &'a mut [bool],
    /// The dominant expression the source read (`Expression as i64`), or [`NOT_JUDGED`].
    pub expression: &'a mut [i64],
    /// (N, 7): the source's intensities (0 when not judged).
    pub intensities: &'a mut [f32],
    /// The trial (episode) is in the setting's critical period.
    pub critical: &'a mut [bool],
    /// The trial number of the run, from 1.
    pub trial: &'a mut [i64],
    /// Steps of the trial so far (0 after a reset).
    pub step: &'a mut [i64],
    /// The step crossed the border of a social cell.
    pub crossing: &'a mut [bool],
    /// (N, 3): x, y, heading (0..16) after the step.
    pub pose: &'a mut [f32],
    /// This call reset the env (an autoreset, or a reset).
    pub reset: &'a mut [bool],
}

/// One env's run.
struct Run {
    seed: u64,
    run: u32,
    /// The trial being played (0 before the first reset).
    trial: u32,
    social_on: bool,
    source: Option<Box<dyn AffectSource + Send>>,
    view_seq: u64,
    pose: PoseMsg,
    /// The episode ended; the next step resets it.
    ended: bool,
}

/// N worlds, their sources and schedule positions (see the module doc).
pub struct Envs {
    config: Config,
    setting: Setting,
    social: bool,
    magnitude: f32,
    schedule: Schedule,
    spec: SourceSpec,
    opener: SourceOpener,
    faces: Option<Arc<FaceSet>>,
    live: LiveOptions,
    worlds: Vec<World>,
    runs: Vec<Run>,
}

impl Envs {
    /// `num_envs` envs of `config` in `setting` judged by the source `affect` names
    /// (`config.affect.source` when None), env k playing run `first_run + k`. A
    /// `faces:DIR` source needs its set ([`Envs::set_faces`]) before the first reset.
    pub fn new(
        config: &Config,
        setting: Setting,
        affect: Option<&str>,
        num_envs: usize,
        first_run: u32,
    ) -> Result<Envs, EnvError> {
        if num_envs == 0 {
            return Err(EnvError::NoEnvs);
        }
        let mut config = config.clone();
        if let Some(a) = affect {
            config.affect.source = SourceSpec::parse(a)?;
        }
        config.validate()?;
        let spec = config.affect.source.clone();
        if spec.is_live() {
            return Err(EnvError::Live(spec.to_string()));
        }
        let world = World::new(&config.world)?;
        let magnitude = config.period(setting).map_or(0.0, |p| p.magnitude);
        let seed = config.experiment.seed;
        Ok(Envs {
            social: setting != Setting::None,
            magnitude,
            schedule: Schedule::new(&config, setting),
            opener: SourceOpener::new(spec.clone()),
            spec,
            faces: None,
            live: LiveOptions::for_config(&config),
            worlds: vec![world; num_envs],
            runs: (0..num_envs as u32)
                .map(|k| Run {
                    seed,
                    run: first_run + k,
                    trial: 0,
                    social_on: false,
                    source: None,
                    view_seq: 0,
                    pose: PoseMsg::default(),
                    ended: false,
                })
                .collect(),
            config,
            setting,
        })
    }

    pub fn num_envs(&self) -> usize {
        self.runs.len()
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn setting(&self) -> Setting {
        self.setting
    }

    pub fn spec(&self) -> &SourceSpec {
        &self.spec
    }

    /// The classified face set of a `faces:DIR` source (classified by the caller, as
    /// `affect_proc::FaceSet::load` does in the embedded interpreter).
    pub fn set_faces(&mut self, set: FaceSet) {
        self.faces = Some(Arc::new(set));
    }

    /// The run env k plays, and its base seed.
    pub fn run_of(&self, k: usize) -> (u32, u64) {
        (self.runs[k].run, self.runs[k].seed)
    }

    /// Open env k's source for its (seed, run).
    fn open_source(&mut self, k: usize) -> Result<Box<dyn AffectSource + Send>, EnvError> {
        let (run, seed) = self.run_of(k);
        self.config.experiment.seed = seed;
        if let SourceSpec::Faces(_) = self.spec {
            let set = self.faces.clone().ok_or_else(|| {
                EnvError::FacesUnclassified(self.config.affect.source.to_string())
            })?;
            return Ok(Box::new(affect_proc::source_opener::faces(
                &self.config,
                set,
                run,
            )?));
        }
        Ok(self.opener.open(&self.config, run, &self.live)?)
    }

    /// Reset env k into row k of `out`: with a seed, the run starts over (trial 1, its
    /// source opened anew for (seed, run)); without, its next trial starts.
    pub fn reset(&mut self, k: usize, seed: Option<u64>, out: &mut Batch) -> Result<(), EnvError> {
        if let Some(seed) = seed {
            let r = &mut self.runs[k];
            r.seed = seed;
            r.trial = 0;
            r.source = None;
            r.view_seq = 0;
        }
        if self.runs[k].source.is_none() {
            let source = self.open_source(k)?;
            self.runs[k].source = Some(source);
        }
        let world = &mut self.worlds[k];
        let percept = world.reset();
        let r = &mut self.runs[k];
        r.trial += 1;
        r.social_on = self.schedule.in_critical_period(r.trial);
        r.pose = PoseMsg::from(world.pose());
        r.ended = false;
        out.obs[k * PERCEPT_LEN..(k + 1) * PERCEPT_LEN].copy_from_slice(&percept);
        out.reward[k] = 0.0;
        out.terminated[k] = false;
        out.truncated[k] = false;
        out.crossing[k] = false;
        out.step[k] = 0;
        out.reset[k] = true;
        self.write_common(k, None, out);
        Ok(())
    }

    /// Reset every env (`seeds[k]` for env k, see [`Envs::reset`]).
    pub fn reset_all(&mut self, seeds: Option<&[u64]>, out: &mut Batch) -> Result<(), EnvError> {
        self.check(out)?;
        if let Some(s) = seeds {
            self.check_len("seeds", s.len())?;
        }
        for k in 0..self.num_envs() {
            self.reset(k, seeds.map(|s| s[k]), out)?;
        }
        Ok(())
    }

    /// The judgement, trial, schedule and pose columns of row k.
    fn write_common(
        &self,
        k: usize,
        read: Option<&affectrl_shared::messages::Affect>,
        out: &mut Batch,
    ) {
        let r = &self.runs[k];
        let row = &mut out.intensities[k * EXPRESSIONS..(k + 1) * EXPRESSIONS];
        match read {
            Some(a) => {
                let e = a.dominant();
                out.judged[k] = true;
                out.expression[k] = e as i64;
                row.copy_from_slice(&a.intensities);
                out.r_human[k] = f64::from(if r.social_on {
                    match e {
                        Expression::Happy => self.magnitude,
                        Expression::Fear => -self.magnitude,
                        _ => 0.0,
                    }
                } else {
                    0.0
                });
            }
            None => {
                out.judged[k] = false;
                out.expression[k] = NOT_JUDGED;
                row.fill(0.0);
                out.r_human[k] = 0.0;
            }
        }
        out.critical[k] = r.social_on;
        out.trial[k] = i64::from(r.trial);
        out.pose[k * 3] = r.pose.x;
        out.pose[k * 3 + 1] = r.pose.y;
        out.pose[k * 3 + 2] = f32::from(r.pose.heading);
    }

    fn check_len(&self, what: &'static str, got: usize) -> Result<(), EnvError> {
        let want = self.num_envs();
        if got != want {
            return Err(EnvError::Shape { what, got, want });
        }
        Ok(())
    }

    fn check(&self, out: &Batch) -> Result<(), EnvError> {
        let n = self.num_envs();
        let shapes: [(&'static str, usize, usize); 14] = [
            ("obs", out.obs.len(), n * PERCEPT_LEN),
            ("reward", out.reward.len(), n),
            ("terminated", out.terminated.len(), n),
            ("truncated", out.truncated.len(), n),
            ("r_human", out.r_human.len(), n),
            ("judged", out.judged.len(), n),
            ("expression", out.expression.len(), n),
            ("intensities", out.intensities.len(), n * EXPRESSIONS),
            ("critical", out.critical.len(), n),
            ("trial", out.trial.len(), n),
            ("step", out.step.len(), n),
            ("crossing", out.crossing.len(), n),
            ("pose", out.pose.len(), n * 3),
            ("reset", out.reset.len(), n),
        ];
        for (what, got, want) in shapes {
            if got != want {
                return Err(EnvError::Shape { what, got, want });
            }
        }
        Ok(())
    }

    /// Step every env with `actions[k]` (an env whose episode ended is reset instead,
    /// its action ignored), writing row k of `out`.
    pub fn step(&mut self, actions: &[i64], out: &mut Batch) -> Result<(), EnvError> {
        self.check(out)?;
        self.check_len("actions", actions.len())?;
        for (k, &a) in actions.iter().enumerate() {
            if self.runs[k].trial == 0 {
                return Err(EnvError::NotReset(k));
            }
            if !self.runs[k].ended && !(0..Action::ALL.len() as i64).contains(&a) {
                return Err(EnvError::Action { env: k, action: a });
            }
        }
        for (k, &a) in actions.iter().enumerate() {
            if self.runs[k].ended {
                self.reset(k, None, out)?;
                continue;
            }
            let action = Action::ALL[a as usize];
            self.step_one(k, action, out);
        }
        Ok(())
    }

    fn step_one(&mut self, k: usize, action: Action, out: &mut Batch) {
        let o = self.worlds[k].step(action);
        let r = &mut self.runs[k];
        let before = r.pose;
        r.pose = PoseMsg::from(o.after);
        r.ended = o.food || o.capped;
        let read = if self.social && o.crossing {
            r.view_seq += 1;
            let view = View {
                seq: r.view_seq,
                agent: k as u32,
                trial: r.trial,
                step: o.step,
                action: action as u8,
                food: u8::from(o.food),
                social_on: u8::from(r.social_on),
                _pad: 0,
                before,
                after: r.pose,
            };
            r.source
                .as_mut()
                .expect("a source is opened at every reset")
                .observe(&view)
        } else {
            None
        };
        out.obs[k * PERCEPT_LEN..(k + 1) * PERCEPT_LEN].copy_from_slice(&o.percept);
        out.reward[k] = f64::from(o.reward);
        out.terminated[k] = o.food;
        out.truncated[k] = o.capped;
        out.crossing[k] = o.crossing;
        out.step[k] = i64::from(o.step);
        out.reset[k] = false;
        self.write_common(k, read.as_ref(), out);
    }
}

/// Owned arrays of a [`Batch`], for the Rust tests and benchmarks.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OwnedBatch {
    pub obs: Vec<f32>,
    pub reward: Vec<f64>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub r_human: Vec<f64>,
    pub judged: Vec<bool>,
    pub expression: Vec<i64>,
    pub intensities: Vec<f32>,
    pub critical: Vec<bool>,
    pub trial: Vec<i64>,
    pub step: Vec<i64>,
    pub crossing: Vec<bool>,
    pub pose: Vec<f32>,
    pub reset: Vec<bool>,
}

impl OwnedBatch {
    pub fn new(n: usize) -> OwnedBatch {
        OwnedBatch {
            obs: vec![0.0; n * PERCEPT_LEN],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            r_human: vec![0.0; n],
            judged: vec![false; n],
            expression: vec![0; n],
            intensities: vec![0.0; n * EXPRESSIONS],
            critical: vec![false; n],
            trial: vec![0; n],
            step: vec![0; n],
            crossing: vec![false; n],
            pose: vec![0.0; n * 3],
            reset: vec![false; n],
        }
    }

    pub fn batch(&mut self) -> Batch<'_> {
        Batch {
            obs: &mut self.obs,
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            r_human: &mut self.r_human,
            judged: &mut self.judged,
            expression: &mut self.expression,
            intensities: &mut self.intensities,
            critical: &mut self.critical,
            trial: &mut self.trial,
            step: &mut self.step,
            crossing: &mut self.crossing,
            pose: &mut self.pose,
            reset: &mut self.reset,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use agent_proc::{new_learner, Experience, Judgement};

    fn config(trials: u32) -> Config {
        let mut c = Config::default();
        c.experiment.trials = trials;
        c.world.max_steps = 1500;
        c.social.b.first = 2;
        c.social.b.last = 4;
        c.social.c.first = 2;
        c.social.c.last = 4;
        c
    }

    /// Plays runs 0..n of `setting` with the chapter's agent through `Envs`, as the
    /// Python driver does; returns (run, trial, steps, censored, social_steps).
    fn play(c: &Config, setting: Setting, n: usize) -> Vec<(u32, u32, u32, bool, u32)> {
        let mut envs = Envs::new(c, setting, None, n, 0).unwrap();
        let mut b = OwnedBatch::new(n);
        envs.reset_all(None, &mut b.batch()).unwrap();
        let mut agents: Vec<_> = (0..n as u32)
            .map(|run| new_learner(c, setting, c.experiment.seed, run))
            .collect();
        for a in agents.iter_mut() {
            a.begin_trial(1);
        }
        let mut social = vec![0u32; n];
        let mut rows = Vec::new();
        let mut actions = vec![0i64; n];
        let mut done = vec![false; n];
        while done.iter().any(|d| !d) {
            let prev = b.clone();
            for k in 0..n {
                let s: [f32; PERCEPT_LEN] = prev.obs[k * 24..(k + 1) * 24].try_into().unwrap();
                let ended = prev.terminated[k] || prev.truncated[k];
                actions[k] = if ended || done[k] {
                    0
                } else {
                    agents[k].select(&s).index() as i64
                };
            }
            envs.step(&actions, &mut b.batch()).unwrap();
            for k in 0..n {
                if done[k] {
                    continue;
                }
                if b.reset[k] {
                    agents[k].begin_trial(b.trial[k] as u32);
                    social[k] = 0;
                    continue;
                }
                let s: [f32; PERCEPT_LEN] = prev.obs[k * 24..(k + 1) * 24].try_into().unwrap();
                let s2: [f32; PERCEPT_LEN] = b.obs[k * 24..(k + 1) * 24].try_into().unwrap();
                let judgement = if b.judged[k] {
                    Judgement::Expressed(Expression::ALL[b.expression[k] as usize])
                } else {
                    Judgement::NotJudged
                };
                let rep = agents[k].learn(&Experience {
                    s: &s,
                    action: Action::ALL[actions[k] as usize],
                    env_reward: b.reward[k] as f32,
                    s_next: &s2,
                    food: b.terminated[k],
                    judgement,
                });
                social[k] += u32::from(rep.social_given);
                if b.terminated[k] || b.truncated[k] {
                    rows.push((
                        k as u32,
                        b.trial[k] as u32,
                        b.step[k] as u32,
                        b.truncated[k],
                        social[k],
                    ));
                    done[k] = b.trial[k] >= i64::from(c.experiment.trials);
                }
            }
        }
        rows.sort();
        rows
    }

    /// What `affectrl run --in-process` plays (`affectrl::runs::experiment`).
    fn in_process(c: &Config, setting: Setting, n: u32) -> Vec<(u32, u32, u32, bool, u32)> {
        let runs: Vec<u32> = (0..n).collect();
        let mut rows = Vec::new();
        affectrl::runs::experiment::run_many(c, setting, &runs, 1, |r| {
            rows.push((r.run, r.trial, r.steps, r.censored, r.social_steps));
            Ok(())
        })
        .unwrap();
        rows.sort();
        rows
    }

    #[test]
    fn stepping_after_the_end_resets_and_reports_the_next_trial() {
        let mut c = config(3);
        c.world.max_steps = 5;
        let mut envs = Envs::new(&c, Setting::B, None, 2, 0).unwrap();
        let mut b = OwnedBatch::new(2);
        envs.reset_all(None, &mut b.batch()).unwrap();
        let start = b.obs.clone();
        assert_eq!(b.trial, vec![1, 1]);
        for i in 1..=5 {
            envs.step(&[1, 2], &mut b.batch()).unwrap();
            assert_eq!(b.step, vec![i, i]);
        }
        assert_eq!(b.truncated, vec![true, true]);
        // Any action, even one out of range, is ignored by the autoreset.
        envs.step(&[99, 0], &mut b.batch()).unwrap();
        assert_eq!(b.reset, vec![true, true]);
        assert_eq!(b.trial, vec![2, 2]);
        assert_eq!(b.critical, vec![true, true]);
        assert_eq!(
            (b.reward.clone(), b.truncated.clone()),
            (vec![0.0; 2], vec![false; 2])
        );
        assert_eq!(b.obs, start);
        let e = envs.step(&[5, 0], &mut b.batch()).unwrap_err();
        assert_eq!(e.to_string(), "action 5 of env 0 is not in 0..5");
        // A seeded reset starts the run over.
        envs.reset_all(Some(&[7, 8]), &mut b.batch()).unwrap();
        assert_eq!(b.trial, vec![1, 1]);
        assert_eq!(envs.run_of(1), (1, 8));
    }

    #[test]
    fn a_live_source_and_an_unclassified_face_set_are_one_line_errors() {
        let c = config(3);
        let e = Envs::new(&c, Setting::B, Some("camera:0"), 1, 0)
            .err()
            .unwrap();
        assert!(e.to_string().contains("live source"), "{e}");
        let mut envs = Envs::new(&c, Setting::B, Some("faces:/nonexistent"), 1, 0).unwrap();
        let mut b = OwnedBatch::new(1);
        let e = envs.reset_all(None, &mut b.batch()).unwrap_err();
        assert!(e.to_string().contains("classified first"), "{e}");
        assert!(Envs::new(&c, Setting::B, None, 0, 0).is_err());
    }

    #[test]
    fn a_shape_mismatch_is_named() {
        let c = config(3);
        let mut envs = Envs::new(&c, Setting::B, None, 2, 0).unwrap();
        let mut b = OwnedBatch::new(2);
        envs.reset_all(None, &mut b.batch()).unwrap();
        let e = envs.step(&[0], &mut b.batch()).unwrap_err();
        assert_eq!(e.to_string(), "actions has 1 entries, not 2");
        let mut small = OwnedBatch::new(1);
        let e = envs.step(&[0, 0], &mut small.batch()).unwrap_err();
        assert_eq!(e.to_string(), "obs has 24 entries, not 48");
    }

    #[test]
    fn the_agent_through_the_envs_plays_the_in_process_trials() {
        for source in ["oracle", "noisy-oracle"] {
            let mut c = config(5);
            c.affect.source = source.parse().unwrap();
            c.affect.error_probability = 0.2;
            c.affect.miss_probability = 0.2;
            for setting in [Setting::B, Setting::C] {
                let rows = play(&c, setting, 4);
                assert_eq!(rows, in_process(&c, setting, 4), "{source} {setting}");
                assert!(
                    rows.iter().any(|r| r.4 > 0),
                    "{source} {setting}: no social reward"
                );
            }
        }
    }
}
