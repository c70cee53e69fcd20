//! In-process experiments: the world library and an affect source as the environment of
//! the one experiment loop (`agent_proc::experiment_loop`), the same loop the agent
//! process runs over iceoryx2, so both give the same numbers.

use affect_proc::{AffectSource, FacesTally};
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::messages::{PoseMsg, View, ViewMsg};
use agent_proc::{
    Environment, ExperimentLoop, Judgement, LoopError, PausedRun, RunCheckpoint, SlotAct,
    StepOutcome, TrialStart,
};
use std::collections::BTreeMap;
use world_proc::World;

/// Where a run's checkpoints go: every `every` trials its state is handed to `keep`
/// (the sweep's writer, which puts it beside trials.csv).
pub struct Checkpoints {
    pub every: u32,
    pub keep: Box<dyn FnMut(RunCheckpoint) -> anyhow::Result<()> + Send>,
}

pub use crate::results::TrialRecord;

/// The in-process environment of the experiment loop: one world and, per run, one
/// affect source per slot (the source a config names, opened for that run: the noisy
/// tutor seeded per run, one replay per run, a `faces:DIR` source per run over the
/// face set read once). Live sources are refused: they need a person's pace, which only
/// the process trio gives.
pub struct LocalEnvironment {
    config: Config,
    opener: affect_proc::SourceOpener,
    worlds: Vec<World>,
    sources: Vec<Option<(u32, Box<dyn AffectSource + Send>)>>,
    view_seq: Vec<u64>,
    /// What the `faces:DIR` sources of finished runs showed and read.
    faces_done: Option<FacesTally>,
    /// Views to show the source of a run resumed from a checkpoint before it judges
    /// (what the source of the interrupted run had been shown).
    replay: BTreeMap<u32, Vec<View>>,
    /// Where checkpoints go (none: dropped).
    keep_checkpoint: Option<Box<dyn FnMut(RunCheckpoint) -> anyhow::Result<()> + Send>>,
}

impl LocalEnvironment {
    /// `slots` worlds of `config`, and the source `config.affect.source` names.
    pub fn new(config: &Config, slots: usize) -> anyhow::Result<LocalEnvironment> {
        let spec = &config.affect.source;
        if spec.is_live() {
            anyhow::bail!(
                "affect.source = \"{}\" is a live source: in-process runs cannot pace it for a \
                 person; run it over the process trio (`affectrl run` without --in-process)",
                config.affect.source
            );
        }
        let world = World::new(&config.world)?;
        let slots = slots.max(1);
        Ok(LocalEnvironment {
            config: config.clone(),
            opener: affect_proc::SourceOpener::for_config(config),
            worlds: vec![world; slots],
            sources: (0..slots).map(|_| None).collect(),
            view_seq: vec![0; slots],
            faces_done: None,
            replay: BTreeMap::new(),
            keep_checkpoint: None,
        })
    }

    /// What the `faces:DIR` sources showed and read on the judged steps so far (None
    /// for the other sources).
    pub fn faces_tally(&self) -> Option<FacesTally> {
        let mut total = self.faces_done;
        for (_, source) in self.sources.iter().flatten() {
            if let Some(t) = source.faces_tally() {
                total.get_or_insert_with(FacesTally::default).add(&t);
            }
        }
        total
    }

    /// Judge `run` in `slot` with `source` (a fork of the source that judged the run so
    /// far) instead of a source opened anew at its next reset.
    fn install_source(&mut self, slot: usize, run: u32, source: Box<dyn AffectSource + Send>) {
        self.sources[slot] = Some((run, source));
    }

    /// The world of `slot`.
    pub fn world(&self, slot: usize) -> &World {
        &self.worlds[slot]
    }

    /// Start `start`'s trial in `slot` (a new run opens its own affect source).
    fn reset(&mut self, slot: usize, start: TrialStart) -> anyhow::Result<StepOutcome> {
        if self.sources[slot]
            .as_ref()
            .is_none_or(|(run, _)| *run != start.run)
        {
            // One source per run (a recording is read once and shared by its runs).
            let mut source = self.opener.open(
                &self.config,
                start.run,
                &affect_proc::LiveOptions::for_config(&self.config),
            )?;
            // A run resumed from a checkpoint: its source sees again what the
            // interrupted run's saw, and is then in the state that one was in.
            for view in self.replay.remove(&start.run).unwrap_or_default() {
                source.observe(&view);
            }
            if let Some(t) = self.sources[slot]
                .replace((start.run, source))
                .and_then(|(_, old)| old.faces_tally())
            {
                self.faces_done
                    .get_or_insert_with(FacesTally::default)
                    .add(&t);
            }
        }
        let world = &mut self.worlds[slot];
        let percept = world.reset();
        Ok(StepOutcome {
            percept,
            pose: PoseMsg::from(world.pose()),
            ..Default::default()
        })
    }
}

impl Environment for LocalEnvironment {
    type Error = anyhow::Error;

    fn step(&mut self, acts: &[SlotAct], outcomes: &mut [StepOutcome]) -> anyhow::Result<()> {
        for (k, act) in acts.iter().enumerate() {
            outcomes[k] = match *act {
                SlotAct::Idle => continue,
                SlotAct::Reset(start) => self.reset(k, start)?,
                SlotAct::Step(action) => {
                    let out = self.worlds[k].step(action);
                    let view_seq = if out.crossing {
                        self.view_seq[k] += 1;
                        self.view_seq[k]
                    } else {
                        0
                    };
                    StepOutcome {
                        percept: out.percept,
                        pose: PoseMsg::from(out.after),
                        reward: out.reward,
                        food: out.food,
                        capped: out.capped,
                        step: out.step,
                        crossing: out.crossing,
                        in_social: out.in_social,
                        view_seq,
                    }
                }
            };
        }
        Ok(())
    }

    fn checkpoint(&mut self, _slot: usize, state: RunCheckpoint) -> anyhow::Result<()> {
        match &mut self.keep_checkpoint {
            Some(keep) => keep(state),
            None => Ok(()),
        }
    }

    fn judge(&mut self, slot: usize, view: &ViewMsg) -> anyhow::Result<Judgement> {
        let (_, source) = self.sources[slot]
            .as_mut()
            .expect("a source is opened at every reset");
        Ok(match source.observe(&view.view) {
            Some(affect) => Judgement::Expressed(affect.dominant()),
            None => Judgement::NotJudged,
        })
    }
}

/// What finished runs did: their steps (for throughput reports) and, for a
/// `faces:DIR` source, what it showed and read.
pub struct RunSummary {
    pub steps: u64,
    pub faces: Option<FacesTally>,
}

/// Run `runs` of `setting` in-process on `slots` slots of the one experiment loop,
/// handing each trial's record to `sink` as soon as it is done.
pub fn run_many(
    config: &Config,
    setting: Setting,
    runs: &[u32],
    slots: usize,
    mut sink: impl FnMut(&TrialRecord) -> anyhow::Result<()>,
) -> anyhow::Result<RunSummary> {
    let mut env = LocalEnvironment::new(config, slots)?;
    let mut experiment = ExperimentLoop::new(config, setting, runs, slots);
    run_to_end(&mut experiment, &mut env, &mut sink)?;
    Ok(RunSummary {
        steps: experiment.steps(),
        faces: env.faces_tally(),
    })
}

/// Run `experiment` to its end, each trial's record (labelled with its setting) to
/// `sink`.
fn run_to_end(
    experiment: &mut ExperimentLoop,
    env: &mut LocalEnvironment,
    sink: &mut impl FnMut(&TrialRecord) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let setting = experiment.setting();
    experiment
        .run(env, |done| {
            sink(&TrialRecord {
                setting,
                run: done.run,
                trial: done.trial,
                steps: done.outcome.steps,
                censored: done.outcome.censored,
                social_steps: done.outcome.social_steps,
                missing_affect: done.outcome.missing_affect,
                wall_s: done.wall_s,
            })
        })
        .map_err(|e| match e {
            LoopError::Env(e) => e,
            diverged => anyhow::anyhow!("{diverged}"),
        })
}

/// A run paused after the trials that several settings share
/// (`Schedule::shared_trials`), ready to go on in each of them ([`run_shared`]).
pub struct SharedStart {
    paused: PausedRun,
    /// The source that judged the shared trials, when they were played in a social
    /// setting (its state is where a social setting's source would be).
    source: Option<Box<dyn AffectSource + Send>>,
    /// Steps of the shared trials.
    pub steps: u64,
}

impl SharedStart {
    pub fn run(&self) -> u32 {
        self.paused.run
    }

    /// The start of the rest of the run in `setting`: a fork of the learner with
    /// `setting`'s schedule and, for a social setting, a fork of the source that judged
    /// the shared trials (setting none never asks its source, so it opens a fresh one,
    /// and a `faces:DIR` tally counts only what its setting showed).
    pub fn fork(&self, config: &Config, setting: Setting) -> anyhow::Result<SharedStart> {
        let source = if setting == Setting::None {
            None
        } else {
            let judged = self.source.as_ref().ok_or_else(|| {
                anyhow::anyhow!(
                    "run {}: its shared trials were played unjudged (setting none); setting {setting} cannot go on from them",
                    self.run()
                )
            })?;
            Some(judged.fork().ok_or_else(|| {
                anyhow::anyhow!(
                    "affect.source = \"{}\" cannot be copied to go on in setting {setting}",
                    config.affect.source
                )
            })?)
        };
        Ok(SharedStart {
            paused: self.paused.fork(config, setting),
            source,
            steps: self.steps,
        })
    }
}

/// Play trials 1..=`trials` of `run` once for the settings that share them, as `lead`
/// (a social one among them, if any, so that the source judges the steps a social
/// setting's does); each trial's record (labelled `lead`) goes to `sink`.
pub fn run_shared(
    config: &Config,
    lead: Setting,
    run: u32,
    trials: u32,
    mut sink: impl FnMut(&TrialRecord) -> anyhow::Result<()>,
) -> anyhow::Result<SharedStart> {
    let mut env = LocalEnvironment::new(config, 1)?;
    let mut experiment = ExperimentLoop::new(config, lead, &[run], 1).pausing_after(trials);
    if config.checkpoint.every_trials > 0 {
        // The rests' checkpoints hold what the source saw in the shared trials too.
        experiment = experiment.recording_judged();
    }
    run_to_end(&mut experiment, &mut env, &mut sink)?;
    let Some(paused) = experiment.take_paused().pop() else {
        anyhow::bail!("run {run} has no trial after the {trials} trials its settings share");
    };
    Ok(SharedStart {
        paused,
        source: match lead {
            Setting::None => None,
            _ => env.sources[0].take().map(|(_, source)| source),
        },
        steps: experiment.steps(),
    })
}

/// Play the rest of a shared run (a [`SharedStart::fork`] for `setting`), with its
/// checkpoints to `checkpoints`.
pub fn run_after_shared(
    config: &Config,
    setting: Setting,
    start: SharedStart,
    checkpoints: Option<Checkpoints>,
    mut sink: impl FnMut(&TrialRecord) -> anyhow::Result<()>,
) -> anyhow::Result<RunSummary> {
    let mut env = LocalEnvironment::new(config, 1)?;
    let run = start.run();
    if let Some(source) = start.source {
        env.install_source(0, run, source);
    }
    let mut experiment = ExperimentLoop::resuming(config, setting, vec![start.paused], 1);
    if let Some(c) = checkpoints {
        experiment = experiment.with_checkpoints(c.every);
        env.keep_checkpoint = Some(c.keep);
    }
    run_to_end(&mut experiment, &mut env, &mut sink)?;
    Ok(RunSummary {
        steps: experiment.steps(),
        faces: env.faces_tally(),
    })
}

/// Play `setting`'s run `run` (from the trial after `from`'s, if given) with its
/// checkpoints to `checkpoints` (see [`run_many`]).
pub fn run_checkpointed(
    config: &Config,
    setting: Setting,
    run: u32,
    from: Option<&RunCheckpoint>,
    checkpoints: Checkpoints,
    mut sink: impl FnMut(&TrialRecord) -> anyhow::Result<()>,
) -> anyhow::Result<RunSummary> {
    let mut env = LocalEnvironment::new(config, 1)?;
    let mut experiment = match from {
        Some(state) => {
            let paused = PausedRun::from_checkpoint(config, state).map_err(|e| {
                anyhow::anyhow!("the checkpoint of setting {setting} run {run}: {e}")
            })?;
            env.replay.insert(run, state.judged.clone());
            ExperimentLoop::resuming(config, setting, vec![paused], 1)
        }
        None => ExperimentLoop::new(config, setting, &[run], 1),
    }
    .with_checkpoints(checkpoints.every);
    env.keep_checkpoint = Some(checkpoints.keep);
    run_to_end(&mut experiment, &mut env, &mut sink)?;
    Ok(RunSummary {
        steps: experiment.steps(),
        faces: env.faces_tally(),
    })
}

/// Run all trials of one run (see [`run_many`]).
pub fn run_one(
    config: &Config,
    setting: Setting,
    run: u32,
    sink: impl FnMut(&TrialRecord) -> anyhow::Result<()>,
) -> anyhow::Result<RunSummary> {
    run_many(config, setting, &[run], 1, sink)
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::source_spec::SourceSpec;

    #[test]
    fn a_short_run_finishes_every_trial() {
        let mut c = Config::default();
        c.experiment.trials = 3;
        c.world.max_steps = 300;
        let mut records = Vec::new();
        run_one(&c, Setting::B, 0, |r| {
            records.push(*r);
            Ok(())
        })
        .unwrap();
        assert_eq!(
            records.iter().map(|r| r.trial).collect::<Vec<_>>(),
            vec![1, 2, 3]
        );
        assert!(records
            .iter()
            .all(|r| r.steps <= 300 && (r.censored == (r.steps == 300) || !r.censored)));
    }

    fn trials(config: &Config, setting: Setting, runs: &[u32], slots: usize) -> Vec<TrialRecord> {
        let mut records = Vec::new();
        run_many(config, setting, runs, slots, |r| {
            records.push(TrialRecord { wall_s: 0.0, ..*r });
            Ok(())
        })
        .unwrap();
        records.sort_by_key(|r| (r.run, r.trial));
        records
    }

    #[test]
    fn many_slots_give_the_numbers_of_one_slot_for_every_source() {
        for source in ["oracle", "noisy-oracle"] {
            let mut c = Config::default();
            c.experiment.trials = 6;
            c.world.max_steps = 800;
            c.affect.source = source.parse().unwrap();
            c.affect.delay_steps = 3;
            c.affect.miss_probability = 0.2;
            c.affect.error_probability = 0.2;
            c.social.b.first = 2;
            c.social.b.last = 5;
            let one = trials(&c, Setting::B, &[0, 1, 2, 3, 4], 1);
            let many = trials(&c, Setting::B, &[0, 1, 2, 3, 4], 3);
            assert_eq!(one.len(), 30);
            assert_eq!(one, many, "{source}");
            assert!(
                one.iter().any(|r| r.social_steps > 0),
                "{source}: no social reward"
            );
        }
    }

    #[test]
    fn a_live_source_in_process_is_one_line_saying_to_use_the_trio() {
        let mut c = Config::default();
        c.affect.source = SourceSpec::Camera(0);
        let e = run_one(&c, Setting::B, 0, |_| Ok(()))
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("live source") && e.contains("without --in-process"),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
    }
}
