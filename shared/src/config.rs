//! The experiment config: every number of docs/model.md §1-§10 is a field here, with its default
//! and one line on what it does. One TOML file with `[world]`, `[agent]`, `[social]`,
//! `[affect]` and `[experiment]` sections tells a reader what runs and how.
//!
//! Two presets exist: `chapter-literal` (docs/model.md read literally) and `calibrated`, the
//! default, which changes a few values for the reasons given in docs/calibration.md.
//! Unknown keys and out-of-range values are errors naming the key.

use crate::map::{Map, MapError, COMPACT_MAP, DEFAULT_MAP};
use crate::source_spec::{SourceSpec, SpecError};
use crate::wait_mode::WaitMode;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::path::Path;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("config {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("config key {key}: {message}")]
    Invalid { key: &'static str, message: String },
    #[error("config key world.map: {0}")]
    Map(#[from] MapError),
    #[error("config {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// `affect.source` is not a spec (the spec's own one-line error).
    #[error(transparent)]
    Source(#[from] SpecError),
    #[error("unknown preset {0:?} (known: {known})", known = Preset::NAMES.join(", "))]
    UnknownPreset(String),
}

/// The whole experiment config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Which preset the defaults came from (informational; recorded in results).
    #[serde(default = "default_preset_name")]
    pub preset: String,
    pub world: WorldConfig,
    pub agent: AgentConfig,
    pub social: SocialConfig,
    pub affect: AffectConfig,
    pub experiment: ExperimentConfig,
    pub ipc: IpcConfig,
    /// How the launcher restarts a dead affect process (`--no-restart`: never).
    #[serde(default)]
    pub supervise: SuperviseConfig,
    /// How often a run's state is saved beside trials.csv, to resume within a run.
    #[serde(default)]
    pub checkpoint: CheckpointConfig,
}

fn default_preset_name() -> String {
    Preset::Calibrated.name().to_string()
}

/// docs/model.md §1-§4: the world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    /// The map in the text format of docs/model.md §1 (the file's contents, so a results folder
    /// carries the exact map).
    pub map: String,
    /// Side of a square cell, spatial units.
    pub cell_size: f32,
    /// Heading at the start of every trial (0 east, 4 north, 8 west, 12 south). (choice)
    pub start_heading: u8,
    /// Heading steps of 22.5° per turn action. (choice)
    pub turn_step: u8,
    /// Distance of one forward move, spatial units.
    pub forward_distance: f32,
    /// Radius of the agent's disc, for collisions. (choice)
    pub body_radius: f32,
    /// Distance of the 8 percept sample points from the agent's centre.
    pub sample_distance: f32,
    /// Distance at which a feature reads 1/e (the Gaussian kernel width). (choice)
    pub kernel_width: f32,
    /// Cells whose centres are farther than this from a sample point are not seen.
    pub kernel_cutoff: f32,
    /// Environment reward on the step that ends inside a food cell.
    pub food_reward: f32,
    /// Environment reward on every other step (0 in docs/model.md §4; a cost if negative).
    pub step_reward: f32,
    /// Step cap of a trial; a trial reaching it is recorded as censored. (choice)
    pub max_steps: u32,
}

/// What the negation network N_b of an action not taken is trained on. (choice, open)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NegationTarget {
    /// −T: N_a is minus the value of not taking a.
    Minus,
    /// +T: the chapter's "simply added" read literally.
    Plus,
    /// −(T − V(s)): minus the advantage of what was done instead, so the sign of T no
    /// longer drives the feedback (a named fix, see docs/calibration.md).
    MinusAdvantage,
    /// Negation networks are not used (score = Q_a).
    Off,
}

/// What the action network Q_a of the action taken is trained on. (named fix)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionTarget {
    /// T (the literal reading).
    Value,
    /// T − V(s): the advantage of the action over the state's value, so a rewarded step
    /// no longer lifts one action's network for every state (docs/calibration.md).
    Advantage,
}

/// When the forward-propagation compensation (docs/model.md §7 step 4) runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Compensation {
    /// On every non-food step (the literal reading).
    Always,
    /// Not when s' = s (a blocked move), where it would undo the step's own training
    /// (a named fix, see docs/calibration.md).
    SkipIfUnchanged,
    /// Never.
    Off,
}

/// docs/model.md §5-§8: the learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// Hidden units of every MLP (logistic sigmoid). (choice) One of 8, 12, 16, 24, 32, 48.
    pub hidden: usize,
    /// Initial weights and biases are uniform in [−init_range, init_range]. (choice)
    pub init_range: f32,
    /// Initial output bias of the action networks Q_a (optimism: untried actions are
    /// not scored below tried ones). 0 in the literal reading.
    pub action_init_bias: f32,
    /// Discount factor γ.
    pub gamma: f32,
    /// Boltzmann β at trial 1 …
    pub beta_start: f32,
    /// … rising linearly to this at trial `anneal_trials + 1`.
    pub beta_end: f32,
    /// MLP learning rate η at trial 1 …
    pub learning_rate_start: f32,
    /// … falling linearly to this at trial `anneal_trials + 1`.
    pub learning_rate_end: f32,
    /// x = (t − 1) / anneal_trials in the annealing schedules.
    pub anneal_trials: u32,
    /// Target of the action network of the action taken.
    pub action_target: ActionTarget,
    /// Target of the negation networks of actions not taken. (choice, open)
    pub negation_target: NegationTarget,
    /// Forward-propagation compensation mode.
    pub compensation: Compensation,
    /// Also compensate on the food step (docs/model.md §7: skipped there). Without it the food step
    /// is the one update whose global shift is never undone (docs/calibration.md).
    pub compensate_food_step: bool,
}

/// One social setting's critical period (docs/model.md §9 table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SocialPeriod {
    /// First trial of the critical period (inclusive).
    pub first: u32,
    /// Last trial of the critical period (inclusive).
    pub last: u32,
    /// r_human = ±magnitude for happy / fear.
    pub magnitude: f32,
    /// Learn R(s) during the period and use it after (setting c).
    pub learned: bool,
}

/// Where the learned social reward R(s') is added after the critical period. (choice)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LearnedRewardWhere {
    /// Only on the steps the source judges (the default, docs/model.md §9).
    JudgedSteps,
    /// On every step.
    Everywhere,
}

/// docs/model.md §9: social settings a, b, c.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SocialConfig {
    pub a: SocialPeriod,
    pub b: SocialPeriod,
    pub c: SocialPeriod,
    /// Setting c, after the critical period: add the learned R(s') on the judged steps
    /// only (`judged-steps`, the default) or on every step (`everywhere`). (choice)
    pub learned_reward_where: LearnedRewardWhere,
}

/// Which rule the scripted oracle judges by. (choice)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OracleRule {
    /// docs/model.md §10: judge the steps crossing an `E` border; leaving into G happy, leaving
    /// elsewhere fear, entering from G fear, entering from elsewhere neutral.
    Exit,
    /// The exit rule made potential-based: entering `E` from elsewhere than G is happy
    /// (the robot came the right way to the junction) instead of neutral, so every loop
    /// through `E` nets exactly zero and a wandering robot is not taught that `E` itself
    /// is bad (docs/calibration.md).
    Potential,
}

/// The face detector of the built-in face classifier (`affectrl_face.Classifier(detector=...)`,
/// affect-proc/python/README.md): MediaPipe's BlazeFace short-range model (the default),
/// its full-range model, or OpenCV's Haar frontal-face cascade (the earlier default).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum FaceDetector {
    #[default]
    Blazeface,
    BlazefaceFull,
    Haar,
}

impl FaceDetector {
    pub const ALL: [FaceDetector; 3] = [
        FaceDetector::Blazeface,
        FaceDetector::BlazefaceFull,
        FaceDetector::Haar,
    ];

    /// The name `affectrl_face.Classifier(detector=...)` takes (and the config's).
    pub fn name(self) -> &'static str {
        match self {
            FaceDetector::Blazeface => "blazeface",
            FaceDetector::BlazefaceFull => "blazeface-full",
            FaceDetector::Haar => "haar",
        }
    }
}

impl std::fmt::Display for FaceDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The affect source and the tutor's imperfections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AffectConfig {
    /// `oracle`, `noisy-oracle`, `replay:FILE`, `camera[:INDEX]`, `video:FILE`,
    /// `images:DIR`, `python:MODULE:FUNCTION`, `faces:DIR`.
    pub source: SourceSpec,
    /// The scripted oracle's rule. (choice)
    pub oracle_rule: OracleRule,
    /// Seconds per step while the agent is in a social cell during a critical period,
    /// with a live source (the chapter: one action per second).
    pub social_step_s: f64,
    /// noisy-oracle: probability that a judgement is missed (no reaction).
    pub miss_probability: f64,
    /// noisy-oracle: probability that the opposite expression is shown.
    pub error_probability: f64,
    /// noisy-oracle: a judgement arrives this many steps late.
    pub delay_steps: u32,
    /// The face detector of the built-in classifier (camera, video:FILE, images:DIR,
    /// faces:DIR). (choice)
    pub detector: FaceDetector,
}

/// Longest `affect.social_step_s`: a person's pace, not a pause (and a value a
/// `Duration` can hold).
pub const MAX_SOCIAL_STEP_S: f64 = 60.0;

/// The social setting of an experiment (docs/model.md §9).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    Deserialize,
    PartialOrd,
    Ord,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Setting {
    None,
    A,
    B,
    C,
}

impl Setting {
    pub const ALL: [Setting; 4] = [Setting::None, Setting::A, Setting::B, Setting::C];

    /// The `Act::lineage` of the rest of a shared run in this setting: judged by a copy
    /// of the shared source as it was after the shared trials (after
    /// `LINEAGE_WHOLE` and `LINEAGE_SHARED`, one value per setting).
    pub fn rest_lineage(self) -> u8 {
        crate::messages::LINEAGE_SHARED
            + 1
            + Setting::ALL.iter().position(|s| *s == self).unwrap_or(0) as u8
    }

    pub fn name(self) -> &'static str {
        match self {
            Setting::None => "none",
            Setting::A => "a",
            Setting::B => "b",
            Setting::C => "c",
        }
    }

    pub fn parse(s: &str) -> Option<Setting> {
        Setting::ALL.into_iter().find(|x| x.name() == s)
    }
}

impl std::fmt::Display for Setting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// docs/model.md §4, §11 "Seeds".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// The social setting (docs/model.md §9): none, a, b or c.
    pub setting: Setting,
    /// Trials per run.
    pub trials: u32,
    /// Runs in the experiment (run indices 0..runs).
    pub runs: u32,
    /// Base seed S; run k uses the generator seeded from (S, k).
    pub seed: u64,
}

/// How the processes of a session wait for each other (IPC runs only). Not a number of the model:
/// it changes how fast a session runs, never its numbers. The flags of `affectrl run`
/// and of the three processes override it (`--wait`, `--affect-timeout-ms`, ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// How world, agent and affect process wait: auto (the default: poll as long as the peer's recent service times, as it reports them, and its wake-up if it slept, then block; block at once when the cores are busy), block (block at once), spin:N (N polls, then block) or poll (busy; a core per process).
    #[serde(serialize_with = "wait_to_text", deserialize_with = "wait_from_text")]
    pub wait: WaitMode,
    /// Longest wait (ms) for a live source's judgement of a step; then it counts as
    /// missing affect (neutral). Deterministic sources are waited for while they live.
    pub affect_timeout_ms: u64,
    /// Longest wait (ms) for every process of the session to connect at the start.
    pub connect_timeout_ms: u64,
    /// When the affect process dies: stop (end the session) or continue (missing affect until a replacement connects).
    pub on_affect_exit: OnAffectExit,
    /// Each learner thread of an agent process steps its agents in two halves that take turns: the world steps one half while the thread learns the other (true, the default), or all of them in one batch, waiting for the world (false).
    pub overlap: bool,
}

fn wait_to_text<S: Serializer>(w: &WaitMode, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(w)
}

fn wait_from_text<'de, D: Deserializer<'de>>(d: D) -> Result<WaitMode, D::Error> {
    let text = String::deserialize(d)?;
    text.parse()
        .map_err(|e| serde::de::Error::custom(format!("ipc.wait: {e}")))
}

/// How `affectrl run` over the trio restarts an affect process that died. Not part of
/// the experiment: like `[ipc]` it changes no number and is left out of a results
/// folder's config.toml.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuperviseConfig {
    /// Restarts of a dead affect process a session allows; one more death ends the session (0: none, as `--no-restart`).
    pub max_restarts: u32,
    /// Wait (ms) before the first restart; doubled for each further restart whose predecessor lived less than healthy_s, up to max_restart_delay_ms.
    pub restart_delay_ms: u64,
    /// Longest wait (ms) before a restart.
    pub max_restart_delay_ms: u64,
    /// A restarted affect process that dies within this many ms of its start is a fault loop: the session ends with one line naming it.
    pub min_uptime_ms: u64,
    /// An affect process that lived this long (s) resets the restart delay to restart_delay_ms.
    pub healthy_s: u64,
}

impl Default for SuperviseConfig {
    fn default() -> SuperviseConfig {
        SuperviseConfig {
            max_restarts: 5,
            restart_delay_ms: 100,
            max_restart_delay_ms: 2000,
            min_uptime_ms: 1000,
            healthy_s: 10,
        }
    }
}

/// Checkpoints within a run: a run's whole state (networks, random generators, trial
/// counter, what its affect source saw) written beside trials.csv every few trials, so
/// a rerun goes on from there instead of from the run's first trial. Not part of the
/// experiment: it changes no number and is left out of a results folder's config.toml.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// Save each run's state after every this many trials (0: never; a rerun then redoes an unfinished run from its first trial).
    pub every_trials: u32,
}

impl Default for CheckpointConfig {
    fn default() -> CheckpointConfig {
        CheckpointConfig { every_trials: 10 }
    }
}

/// What the launcher does when the affect process ends before the agents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum OnAffectExit {
    /// End the session (the default: a dead child ends the session).
    Stop,
    /// Keep the agents running: judged steps count as missing affect until a
    /// replacement (`affectrl affect --session ID`) connects.
    Continue,
}

/// Named starting points for a config.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// docs/model.md read literally.
    ChapterLiteral,
    /// The default: the literal reading plus the changes of docs/calibration.md.
    #[value(alias = "default")]
    Calibrated,
}

impl Preset {
    pub const NAMES: [&'static str; 2] = ["calibrated", "chapter-literal"];

    pub fn name(self) -> &'static str {
        match self {
            Preset::ChapterLiteral => "chapter-literal",
            Preset::Calibrated => "calibrated",
        }
    }

    pub fn parse(name: &str) -> Result<Preset, ConfigError> {
        match name {
            "chapter-literal" => Ok(Preset::ChapterLiteral),
            "calibrated" | "default" => Ok(Preset::Calibrated),
            other => Err(ConfigError::UnknownPreset(other.to_string())),
        }
    }

    pub fn config(self) -> Config {
        let literal = Config::chapter_literal();
        match self {
            Preset::ChapterLiteral => literal,
            Preset::Calibrated => Config::calibrated(literal),
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        Preset::Calibrated.config()
    }
}

impl Config {
    /// docs/model.md read literally.
    pub fn chapter_literal() -> Config {
        let period = |first, last, magnitude, learned| SocialPeriod {
            first,
            last,
            magnitude,
            learned,
        };
        Config {
            preset: Preset::ChapterLiteral.name().to_string(),
            world: WorldConfig {
                map: DEFAULT_MAP.to_string(),
                cell_size: 20.0,
                start_heading: 8,
                turn_step: 1,
                forward_distance: 3.0,
                body_radius: 5.0,
                sample_distance: 20.0,
                kernel_width: 10.0,
                kernel_cutoff: 40.0,
                food_reward: 10.0,
                step_reward: 0.0,
                max_steps: 10_000,
            },
            agent: AgentConfig {
                hidden: 24,
                init_range: 0.1,
                action_init_bias: 0.0,
                gamma: 0.99,
                beta_start: 3.0,
                beta_end: 6.0,
                learning_rate_start: 0.1,
                learning_rate_end: 0.001,
                anneal_trials: 200,
                action_target: ActionTarget::Value,
                negation_target: NegationTarget::Minus,
                compensation: Compensation::Always,
                compensate_food_step: false,
            },
            social: SocialConfig {
                a: period(20, 30, 0.5, false),
                b: period(20, 25, 2.0, false),
                c: period(29, 45, 2.0, true),
                learned_reward_where: LearnedRewardWhere::JudgedSteps,
            },
            affect: AffectConfig {
                source: SourceSpec::Oracle,
                oracle_rule: OracleRule::Exit,
                social_step_s: 1.0,
                miss_probability: 0.2,
                error_probability: 0.1,
                delay_steps: 0,
                detector: FaceDetector::Blazeface,
            },
            experiment: ExperimentConfig {
                setting: Setting::None,
                trials: 200,
                runs: 1,
                seed: 1,
            },
            ipc: IpcConfig {
                wait: WaitMode::Auto,
                affect_timeout_ms: 2000,
                connect_timeout_ms: 30_000,
                on_affect_exit: OnAffectExit::Stop,
                overlap: true,
            },
            supervise: SuperviseConfig::default(),
            checkpoint: CheckpointConfig::default(),
        }
    }

    /// The calibrated default: the literal reading plus the changes that made it learn,
    /// each with its evidence in docs/calibration.md.
    fn calibrated(literal: Config) -> Config {
        let mut c = literal;
        c.preset = Preset::Calibrated.name().to_string();
        // The default map's topology, compact, with food next to junction 2.
        c.world.map = COMPACT_MAP.to_string();
        // Named fixes of the algorithm: rewarded steps no longer lift one action's
        // network for every state, and a blocked move is no longer un-learned.
        c.agent.action_target = ActionTarget::Advantage;
        c.agent.negation_target = NegationTarget::MinusAdvantage;
        c.agent.compensation = Compensation::SkipIfUnchanged;
        // Hidden units that differ between states from the start.
        c.agent.init_range = 0.5;
        // Exploit what was learned: β from 5 to 10 instead of 3 to 6.
        c.agent.beta_start = 5.0;
        c.agent.beta_end = 10.0;
        // The oracle's exit rule made potential-based, so wandering through E is not
        // taught as bad.
        c.affect.oracle_rule = OracleRule::Potential;
        c
    }

    /// Parse a TOML config. Missing sections or keys take their values from the preset
    /// named by `preset` (default `calibrated`); unknown keys are errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let parse_err = |e: toml::de::Error| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string().trim().replace('\n', " "),
        };
        let user: toml::Table = toml::from_str(text).map_err(parse_err)?;
        let preset = match user.get("preset") {
            Some(toml::Value::String(name)) => Preset::parse(name)?,
            Some(_) => {
                return Err(ConfigError::Invalid {
                    key: "preset",
                    message: "must be a string".into(),
                })
            }
            None => Preset::Calibrated,
        };
        let mut merged = toml::Table::try_from(preset.config()).expect("config serialises");
        merge(&mut merged, user);
        let config: Config = merged.try_into().map_err(parse_err)?;
        config.validate()?;
        Ok(config)
    }

    pub fn from_file(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Config::from_toml(&text, &path.display().to_string())
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises to TOML")
    }

    /// The config as a results folder records it: without `[ipc]`, which changes no
    /// number, so a folder resumes and shards merge whatever the processes waited with
    /// (and folders written before `[ipc]` existed compare byte for byte).
    pub fn to_results_toml(&self) -> String {
        /// The config's sections but `[ipc]`, `[supervise]` and `[checkpoint]`, in the
        /// same order.
        #[derive(Serialize)]
        struct Recorded<'a> {
            preset: &'a str,
            world: &'a WorldConfig,
            agent: &'a AgentConfig,
            social: &'a SocialConfig,
            affect: &'a AffectConfig,
            experiment: &'a ExperimentConfig,
        }
        let Config {
            preset,
            world,
            agent,
            social,
            affect,
            experiment,
            ipc: _,
            supervise: _,
            checkpoint: _,
        } = self;
        let recorded = Recorded {
            preset,
            world,
            agent,
            social,
            affect,
            experiment,
        };
        toml::to_string_pretty(&recorded).expect("config serialises to TOML")
    }

    /// The parsed map of `world.map`.
    pub fn map(&self) -> Result<Map, ConfigError> {
        Ok(Map::parse(&self.world.map)?)
    }

    /// The critical period of a setting (None for the non-social setting).
    pub fn period(&self, setting: Setting) -> Option<&SocialPeriod> {
        match setting {
            Setting::None => None,
            Setting::A => Some(&self.social.a),
            Setting::B => Some(&self.social.b),
            Setting::C => Some(&self.social.c),
        }
    }

    /// Check every value's range; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        fn check(
            ok: bool,
            key: &'static str,
            message: impl FnOnce() -> String,
        ) -> Result<(), ConfigError> {
            if ok {
                Ok(())
            } else {
                Err(ConfigError::Invalid {
                    key,
                    message: message(),
                })
            }
        }
        fn positive(v: f32, key: &'static str) -> Result<(), ConfigError> {
            check(v.is_finite() && v > 0.0, key, || {
                format!("{v} must be a finite number > 0")
            })
        }
        fn finite(v: f32, key: &'static str) -> Result<(), ConfigError> {
            check(v.is_finite(), key, || {
                format!("{v} must be a finite number")
            })
        }
        let w = &self.world;
        self.map()?;
        positive(w.cell_size, "world.cell_size")?;
        check(w.start_heading < 16, "world.start_heading", || {
            format!("{} must be in 0..=15", w.start_heading)
        })?;
        check((1..=8).contains(&w.turn_step), "world.turn_step", || {
            format!("{} must be in 1..=8", w.turn_step)
        })?;
        positive(w.forward_distance, "world.forward_distance")?;
        check(
            w.forward_distance < w.cell_size,
            "world.forward_distance",
            || {
                format!(
                    "{} must be smaller than world.cell_size",
                    w.forward_distance
                )
            },
        )?;
        positive(w.body_radius, "world.body_radius")?;
        check(
            w.body_radius < w.cell_size / 2.0,
            "world.body_radius",
            || {
                format!(
                    "{} must be smaller than half of world.cell_size",
                    w.body_radius
                )
            },
        )?;
        positive(w.sample_distance, "world.sample_distance")?;
        positive(w.kernel_width, "world.kernel_width")?;
        positive(w.kernel_cutoff, "world.kernel_cutoff")?;
        check(
            w.kernel_cutoff <= 2.0 * w.cell_size,
            "world.kernel_cutoff",
            || format!("{} must be at most 2 × world.cell_size", w.kernel_cutoff),
        )?;
        finite(w.food_reward, "world.food_reward")?;
        finite(w.step_reward, "world.step_reward")?;
        check(w.max_steps >= 1, "world.max_steps", || {
            "must be at least 1".into()
        })?;

        let a = &self.agent;
        check(
            [8, 12, 16, 24, 32, 48].contains(&a.hidden),
            "agent.hidden",
            || format!("{} must be one of 8, 12, 16, 24, 32, 48", a.hidden),
        )?;
        check(
            a.init_range.is_finite() && a.init_range >= 0.0,
            "agent.init_range",
            || format!("{} must be a finite number >= 0", a.init_range),
        )?;
        finite(a.action_init_bias, "agent.action_init_bias")?;
        check((0.0..=1.0).contains(&a.gamma), "agent.gamma", || {
            format!("{} must be in [0, 1]", a.gamma)
        })?;
        finite(a.beta_start, "agent.beta_start")?;
        finite(a.beta_end, "agent.beta_end")?;
        check(a.beta_start >= 0.0, "agent.beta_start", || {
            "must be >= 0".into()
        })?;
        check(a.beta_end >= 0.0, "agent.beta_end", || {
            "must be >= 0".into()
        })?;
        positive(a.learning_rate_start, "agent.learning_rate_start")?;
        check(
            a.learning_rate_end.is_finite() && a.learning_rate_end >= 0.0,
            "agent.learning_rate_end",
            || "must be a finite number >= 0".into(),
        )?;
        check(a.anneal_trials >= 1, "agent.anneal_trials", || {
            "must be at least 1".into()
        })?;

        for (key, p) in [
            ("social.a", &self.social.a),
            ("social.b", &self.social.b),
            ("social.c", &self.social.c),
        ] {
            check(p.first >= 1 && p.first <= p.last, key, || {
                format!(
                    "critical period {}..={} must have 1 <= first <= last",
                    p.first, p.last
                )
            })?;
            check(p.magnitude.is_finite() && p.magnitude >= 0.0, key, || {
                format!("magnitude {} must be a finite number >= 0", p.magnitude)
            })?;
        }

        let f = &self.affect;
        check(
            (0.0..=MAX_SOCIAL_STEP_S).contains(&f.social_step_s),
            "affect.social_step_s",
            || {
                format!(
                    "{} must be in [0, {MAX_SOCIAL_STEP_S}] seconds",
                    f.social_step_s
                )
            },
        )?;
        check(
            (0.0..=1.0).contains(&f.miss_probability),
            "affect.miss_probability",
            || format!("{} must be in [0, 1]", f.miss_probability),
        )?;
        check(
            (0.0..=1.0).contains(&f.error_probability),
            "affect.error_probability",
            || format!("{} must be in [0, 1]", f.error_probability),
        )?;
        check(f.delay_steps <= 1000, "affect.delay_steps", || {
            format!("{} must be at most 1000", f.delay_steps)
        })?;

        let e = &self.experiment;
        check(e.trials >= 1, "experiment.trials", || {
            "must be at least 1".into()
        })?;
        check(e.runs >= 1, "experiment.runs", || {
            "must be at least 1".into()
        })?;

        let i = &self.ipc;
        for (key, ms) in [
            ("ipc.affect_timeout_ms", i.affect_timeout_ms),
            ("ipc.connect_timeout_ms", i.connect_timeout_ms),
        ] {
            check((1..=3_600_000).contains(&ms), key, || {
                format!("{ms} must be in 1..=3600000 (ms)")
            })?;
        }
        let v = &self.supervise;
        for (key, ms) in [
            ("supervise.restart_delay_ms", v.restart_delay_ms),
            ("supervise.max_restart_delay_ms", v.max_restart_delay_ms),
            ("supervise.min_uptime_ms", v.min_uptime_ms),
            ("supervise.healthy_s", v.healthy_s.saturating_mul(1000)),
        ] {
            check(ms <= 3_600_000, key, || {
                format!("{ms} must be at most 3600000 (ms)")
            })?;
        }
        check(
            v.restart_delay_ms <= v.max_restart_delay_ms,
            "supervise.restart_delay_ms",
            || {
                format!(
                    "{} must not exceed supervise.max_restart_delay_ms ({})",
                    v.restart_delay_ms, v.max_restart_delay_ms
                )
            },
        )?;
        Ok(())
    }
}

/// Overlay `user` onto `base`, table by table.
fn merge(base: &mut toml::Table, user: toml::Table) {
    for (key, value) in user {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(u)) => merge(b, u),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_round_trips_through_toml() {
        let c = Config::default();
        let back = Config::from_toml(&c.to_toml(), "test").unwrap();
        assert_eq!(c, back);
    }

    #[test]
    fn literal_preset_has_the_spec_numbers() {
        let c = Preset::ChapterLiteral.config();
        assert_eq!(c.world.max_steps, 10_000);
        assert_eq!(c.agent.hidden, 24);
        assert_eq!(c.agent.gamma, 0.99);
        assert_eq!(c.social.c.first, 29);
        assert_eq!(c.social.c.last, 45);
        assert_eq!(c.agent.compensation, Compensation::Always);
    }

    /// Every deviation of the default from the literal reading is a named key documented in
    /// docs/calibration.md; this list must change with it. (`[ipc]` is no number of the model;
    /// both presets share it, so it never shows here.)
    #[test]
    fn calibrated_preset_changes_only_the_documented_keys() {
        fn flatten(prefix: &str, t: &toml::Table, out: &mut Vec<(String, toml::Value)>) {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match v {
                    toml::Value::Table(inner) => flatten(&key, inner, out),
                    other => out.push((key, other.clone())),
                }
            }
        }
        let table = |c: Config| {
            let mut out = Vec::new();
            flatten("", &toml::Table::try_from(c).unwrap(), &mut out);
            out
        };
        let literal = table(Preset::ChapterLiteral.config());
        let calibrated = table(Preset::Calibrated.config());
        let changed: Vec<&str> = literal
            .iter()
            .zip(&calibrated)
            .filter(|(a, b)| a != b)
            .map(|(a, _)| a.0.as_str())
            .collect();
        assert_eq!(
            changed,
            vec![
                "affect.oracle_rule",
                "agent.action_target",
                "agent.beta_end",
                "agent.beta_start",
                "agent.compensation",
                "agent.init_range",
                "agent.negation_target",
                "preset",
                "world.map",
            ]
        );
    }

    #[test]
    fn partial_file_takes_the_rest_from_the_preset() {
        let c = Config::from_toml("preset = \"chapter-literal\"\n[agent]\ngamma = 0.95\n", "t")
            .unwrap();
        assert_eq!(c.agent.gamma, 0.95);
        assert_eq!(c.agent.beta_start, 3.0);
        assert_eq!(c.preset, "chapter-literal");
    }

    #[test]
    fn unknown_key_is_an_error_naming_it() {
        let e = Config::from_toml("[agent]\ngama = 0.9\n", "my.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("gama"), "{msg}");
        assert!(msg.contains("my.toml"), "{msg}");
    }

    #[test]
    fn out_of_range_value_is_an_error_naming_the_key() {
        let e = Config::from_toml("[agent]\ngamma = 1.5\n", "t").unwrap_err();
        assert!(e.to_string().contains("agent.gamma"), "{e}");
        let e = Config::from_toml("[agent]\nhidden = 7\n", "t").unwrap_err();
        assert!(e.to_string().contains("agent.hidden"), "{e}");
        let e = Config::from_toml("[social.b]\nfirst = 30\nlast = 20\n", "t").unwrap_err();
        assert!(e.to_string().contains("social.b"), "{e}");
        // A huge pace passed the old check and then panicked in Duration::from_secs_f64.
        for bad in ["1e30", "-0.5", "nan", "inf"] {
            let e = Config::from_toml(&format!("[affect]\nsocial_step_s = {bad}\n"), "t")
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("affect.social_step_s") && !e.contains('\n'),
                "{bad}: {e}"
            );
        }
        assert!(Config::from_toml("[affect]\nsocial_step_s = 60\n", "t").is_ok());
    }

    #[test]
    fn bad_map_is_an_error_naming_line_and_column() {
        let e = Config::from_toml("[world]\nmap = \"###\\n#SX\\n###\\n\"\n", "t").unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("world.map") && msg.contains("line 2, column 3"),
            "{msg}"
        );
    }

    #[test]
    fn wrong_type_is_an_error_naming_the_key() {
        let e = Config::from_toml("[world]\nmax_steps = \"many\"\n", "t").unwrap_err();
        assert!(e.to_string().contains("max_steps"), "{e}");
    }

    #[test]
    fn bad_affect_source_is_an_error_naming_the_spec() {
        let e = Config::from_toml("[affect]\nsource = \"webcam\"\n", "t").unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("affect source 'webcam': unknown kind") && !text.contains('\n'),
            "{e}"
        );
        let c = Config::from_toml("[affect]\nsource = \"camera:1\"\n", "t").unwrap();
        assert_eq!(c.affect.source, SourceSpec::Camera(1));
        assert!(c.affect.source.is_live());
        // Written back as its canonical string, and read again the same.
        let toml_text = toml::to_string(&c).unwrap();
        assert!(toml_text.contains("source = \"camera:1\""), "{toml_text}");
        assert_eq!(
            Config::from_toml(&toml_text, "t").unwrap().affect.source,
            c.affect.source
        );
    }

    #[test]
    fn each_setting_has_its_own_rest_lineage_after_the_shared_one() {
        use crate::messages::{LINEAGE_MAX, LINEAGE_SHARED};
        let lineages: Vec<u8> = Setting::ALL.iter().map(|s| s.rest_lineage()).collect();
        assert_eq!(
            lineages,
            [
                LINEAGE_SHARED + 1,
                LINEAGE_SHARED + 2,
                LINEAGE_SHARED + 3,
                LINEAGE_MAX
            ]
        );
    }

    #[test]
    fn ipc_section_parses_and_its_errors_name_the_key() {
        let c = Config::from_toml(
            "[ipc]\nwait = \"spin:50\"\non_affect_exit = \"continue\"\naffect_timeout_ms = 7\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.ipc.wait, WaitMode::Spin(50));
        assert_eq!(c.ipc.on_affect_exit, OnAffectExit::Continue);
        assert_eq!(c.ipc.affect_timeout_ms, 7);
        assert_eq!(c.ipc.connect_timeout_ms, 30_000);
        for (text, key) in [
            ("[ipc]\nwait = \"fast\"\n", "ipc.wait"),
            ("[ipc]\naffect_timeout_ms = 0\n", "ipc.affect_timeout_ms"),
            ("[ipc]\nconnect_timeout_ms = 0\n", "ipc.connect_timeout_ms"),
            ("[ipc]\non_affect_exit = \"pause\"\n", "on_affect_exit"),
            ("[ipc]\nwiat = \"poll\"\n", "wiat"),
        ] {
            let e = Config::from_toml(text, "t").unwrap_err().to_string();
            assert!(e.contains(key) && !e.contains('\n'), "{text}: {e}");
        }
    }

    #[test]
    fn results_toml_leaves_out_the_ipc_section() {
        let mut c = Config::default();
        c.ipc.wait = WaitMode::Poll;
        let text = c.to_results_toml();
        assert!(!text.contains("[ipc]"), "{text}");
        let back = Config::from_toml(&text, "t").unwrap();
        assert_eq!(back.ipc, Config::default().ipc);
        assert_eq!(back.experiment, c.experiment);
        assert!(c.to_toml().contains("wait = \"poll\""));
        // The same bytes as the whole config's TOML up to its [ipc] section.
        let whole = c.to_toml();
        assert!(whole.starts_with(text.trim_end()), "{text}\n---\n{whole}");
    }

    #[test]
    fn unknown_preset_is_an_error() {
        assert!(Config::from_toml("preset = \"fast\"\n", "t").is_err());
    }
}
