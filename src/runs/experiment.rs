//! In-process experiments: one world, one learner and one affect source per run, driven
//! step by step exactly as the three processes drive them over iceoryx2 (select, act,
//! observe, learn), so both give the same numbers.

use affect_proc::AffectSource;
use affectrl_shared::config::{Config, Setting};
use affectrl_shared::messages::{PoseMsg, View};
use agent_proc::{new_learner, Experience, Judgement, Learner};
use std::time::Instant;
use world_proc::World;

pub use crate::results::TrialRecord;

/// Everything one run needs, built from a config.
pub struct RunState {
    pub world: World,
    pub learner: Box<dyn Learner>,
    pub affect: Box<dyn AffectSource>,
    pub setting: Setting,
    pub run: u32,
    pub agent_index: u32,
    schedule: agent_proc::Schedule,
    seq: u64,
}

/// Steps taken by a finished run (for throughput reports).
pub struct RunSummary {
    pub steps: u64,
}

impl RunState {
    pub fn new(config: &Config, setting: Setting, run: u32) -> anyhow::Result<RunState> {
        let world = World::new(&config.world)?;
        let learner = new_learner(config, setting, config.experiment.seed, run);
        // Any source the config names: oracle, noisy-oracle, replay (and, in a build
        // with Python, the live ones).
        let affect = affect_proc::open_source(config, run, &affect_proc::LiveOptions::default())?;
        Ok(RunState {
            world,
            learner,
            affect,
            setting,
            run,
            agent_index: 0,
            schedule: agent_proc::Schedule::new(config, setting),
            seq: 0,
        })
    }

    /// One trial: select, act, observe, learn until food or the cap.
    pub fn run_trial(&mut self, trial: u32) -> TrialRecord {
        let started = Instant::now();
        self.learner.begin_trial(trial);
        let social_on = u8::from(self.schedule.in_critical_period(trial));
        let mut s = self.world.reset();
        let mut social_steps = 0;
        let mut missing_affect = 0;
        loop {
            let action = self.learner.select(&s);
            let out = self.world.step(action);
            self.seq += 1;
            let view = View {
                seq: self.seq,
                agent: self.agent_index,
                trial,
                step: out.step,
                action: action as u8,
                food: u8::from(out.food),
                social_on,
                _pad: 0,
                before: PoseMsg::from(out.before),
                after: PoseMsg::from(out.after),
            };
            let judgement = match self.affect.observe(&view) {
                Some(affect) => Judgement::Expressed(affect.dominant()),
                None => Judgement::NotJudged,
            };
            let report = self.learner.learn(&Experience {
                s: &s,
                action,
                env_reward: out.reward,
                s_next: &out.percept,
                food: out.food,
                judgement,
            });
            social_steps += u32::from(report.social_given);
            missing_affect += u32::from(report.missing);
            s = out.percept;
            if out.ends_trial() {
                return TrialRecord {
                    setting: self.setting,
                    run: self.run,
                    trial,
                    steps: out.step,
                    censored: out.capped,
                    social_steps,
                    missing_affect,
                    wall_s: started.elapsed().as_secs_f64(),
                };
            }
        }
    }
}

/// Run all trials of one run, handing each record to `sink` as soon as it is done.
pub fn run_one(
    config: &Config,
    setting: Setting,
    run: u32,
    mut sink: impl FnMut(&TrialRecord) -> anyhow::Result<()>,
) -> anyhow::Result<RunSummary> {
    let mut state = RunState::new(config, setting, run)?;
    let mut steps = 0u64;
    for trial in 1..=config.experiment.trials {
        let record = state.run_trial(trial);
        let start = state.world.reset();
        if state.learner.diverged(&start) {
            anyhow::bail!(
                "the agent diverged in run {run}, trial {trial}: a network output is no longer \
                 finite; lower agent.learning_rate_start or agent.init_range"
            );
        }
        steps += u64::from(record.steps);
        sink(&record)?;
    }
    Ok(RunSummary { steps })
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
