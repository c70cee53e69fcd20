//! Opening the source a spec names, with everything it needs from the experiment
//! config: the oracle's map and cell size, the noisy tutor's parameters and seed, the
//! run a replay serves.
//!
//! Every source is opened for one run: the noisy tutor is seeded by it, a replay serves
//! only its samples. A [`SourceOpener`] reads a replay's file once and shares it among
//! the runs it opens.

use crate::faces::{FaceSet, FacesError, FacesSource};
use crate::live::{LiveError, LiveOptions, LiveSource};
use crate::noisy::{NoiseParams, NoisyError, NoisyOracle};
use crate::oracle::Oracle;
use crate::replay::{Recording, Replay, ReplayError};
use crate::source::AffectSource;
use affectrl_shared::config::{Config, ConfigError};
use affectrl_shared::source_spec::{SourceSpec, SpecError};
use std::sync::Arc;
use thiserror::Error;

/// Why a source could not be opened; one line naming the source.
#[derive(Debug, Error)]
pub enum OpenError {
    #[error(transparent)]
    Spec(#[from] SpecError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Noisy(#[from] NoisyError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error(transparent)]
    Live(#[from] LiveError),
    #[error(transparent)]
    Faces(#[from] FacesError),
}

/// Opens the sources of one spec, one per run (or per (agent, run)), sharing what the
/// runs can share: a replay's file is read and checked once, at the first `open`; a
/// face set is read and classified once per process ([`FaceSet::cached`]). The one way
/// a source is opened.
#[derive(Debug, Clone)]
pub struct SourceOpener {
    spec: SourceSpec,
    recording: Option<Arc<Recording>>,
}

impl SourceOpener {
    pub fn new(spec: SourceSpec) -> SourceOpener {
        SourceOpener {
            spec,
            recording: None,
        }
    }

    /// The opener of the config's `affect.source`.
    pub fn for_config(config: &Config) -> SourceOpener {
        SourceOpener::new(config.affect.source.clone())
    }

    pub fn spec(&self) -> &SourceSpec {
        &self.spec
    }

    /// Open the spec for run `run`: the noisy tutor is seeded with
    /// `run_seed(config.experiment.seed, run, Stream::Tutor)`, `replay:FILE` serves the
    /// samples recorded for `run`, `faces:DIR` draws its images with the run's seed;
    /// live sources start with `live` and are used through `observe()` (the newest
    /// sample per step).
    pub fn open(
        &mut self,
        config: &Config,
        run: u32,
        live: &LiveOptions,
    ) -> Result<Box<dyn AffectSource + Send>, OpenError> {
        Ok(match &self.spec {
            SourceSpec::Oracle => Box::new(oracle(config)?),
            SourceSpec::NoisyOracle => Box::new(NoisyOracle::new(
                oracle(config)?,
                NoiseParams::from_config(&config.affect),
                config.experiment.seed,
                run,
            )?),
            SourceSpec::Replay(path) => {
                let recording = match &self.recording {
                    Some(r) => r.clone(),
                    None => self.recording.insert(Recording::open(path)?).clone(),
                };
                Box::new(Replay::new(recording, run))
            }
            SourceSpec::Faces(dir) => Box::new(faces(config, FaceSet::cached(dir, live)?, run)?),
            SourceSpec::Camera(_)
            | SourceSpec::Video(_)
            | SourceSpec::Images(_)
            | SourceSpec::Python(_) => Box::new(LiveSource::start(&self.spec, live)?),
        })
    }
}

/// The `faces:DIR` source of `run`: the configured oracle's judgements shown as the
/// images of `set`, drawn with `run_seed(config.experiment.seed, run, Stream::Faces)`.
pub fn faces(config: &Config, set: Arc<FaceSet>, run: u32) -> Result<FacesSource, ConfigError> {
    Ok(FacesSource::new(
        oracle(config)?,
        config.world.cell_size,
        set,
        config.experiment.seed,
        run,
    ))
}

/// The scripted oracle for the config's map, cell size and `affect.oracle_rule`.
pub fn oracle(config: &Config) -> Result<Oracle, ConfigError> {
    Ok(Oracle::with_rule(
        config.map()?,
        config.world.cell_size,
        config.affect.oracle_rule,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::messages::SourceKind;

    fn open_source(
        c: &Config,
        run: u32,
        live: &LiveOptions,
    ) -> Result<Box<dyn AffectSource + Send>, OpenError> {
        SourceOpener::for_config(c).open(c, run, live)
    }

    use affectrl_shared::messages::PoseMsg;

    /// The pose at the centre of cell `p`.
    fn centre(size: f32, p: affectrl_shared::CellPos) -> PoseMsg {
        PoseMsg {
            x: (p.col as f32 + 0.5) * size,
            y: (p.row as f32 + 0.5) * size,
            heading: 0,
            _pad: [0; 3],
        }
    }

    #[test]
    fn opens_the_configured_oracles_and_names_a_missing_replay() {
        let mut c = Config::default();
        let o = open_source(&c, 0, &LiveOptions::default()).unwrap();
        assert_eq!(o.kind(), SourceKind::Oracle);
        c.affect.source = "noisy-oracle".parse().unwrap();
        let n = open_source(&c, 3, &LiveOptions::default()).unwrap();
        assert_eq!(n.kind(), SourceKind::NoisyOracle);
        c.affect.source = "replay:/nonexistent/x.jsonl".parse().unwrap();
        let e = open_source(&c, 0, &LiveOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("replay file /nonexistent/x.jsonl"), "{e}");
    }

    #[test]
    fn the_oracle_follows_the_configured_rule() {
        use affectrl_shared::config::OracleRule;
        use affectrl_shared::messages::View;
        // Entering a social cell from a cell that is not G: neutral under the exit rule,
        // different under the potential rule; the opened oracle must agree with Oracle::with_rule.
        let mut c = Config::default();
        let map = c.map().unwrap();
        let e = map.social_cells()[0];
        let size = c.world.cell_size;
        let centre = |p| centre(size, p);
        let mut differ = 0;
        for n in affectrl_shared::Map::neighbours4(e) {
            let view = View {
                before: centre(n),
                after: centre(e),
                ..Default::default()
            };
            let judge = |rule| Oracle::with_rule(map.clone(), size, rule).observe(&view);
            differ += usize::from(judge(OracleRule::Exit) != judge(OracleRule::Potential));
        }
        assert!(
            differ > 0,
            "the two rules must differ on some step for this test"
        );
        for rule in [OracleRule::Exit, OracleRule::Potential] {
            c.affect.oracle_rule = rule;
            let mut opened = open_source(&c, 0, &LiveOptions::default()).unwrap();
            let mut direct = Oracle::with_rule(map.clone(), size, rule);
            for n in affectrl_shared::Map::neighbours4(e) {
                for (from, to) in [(n, e), (e, n)] {
                    let view = View {
                        before: centre(from),
                        after: centre(to),
                        ..Default::default()
                    };
                    assert_eq!(
                        opened.observe(&view).map(|a| a.intensities),
                        direct.observe(&view).map(|a| a.intensities),
                        "{rule:?} {from:?} -> {to:?}"
                    );
                }
            }
        }
    }

    /// Steps that walk in and out of the social cells of the default map.
    fn walk(c: &Config, trials: u32, steps: u32) -> Vec<affectrl_shared::messages::View> {
        use affectrl_shared::messages::View;
        let map = c.map().unwrap();
        let size = c.world.cell_size;
        let centre = |p| centre(size, p);
        let mut cells = Vec::new();
        for e in map.social_cells() {
            for n in affectrl_shared::Map::neighbours4(e) {
                cells.extend([n, e]);
            }
        }
        let mut out = Vec::new();
        for trial in 1..=trials {
            for step in 1..=steps {
                let i = (step + trial) as usize;
                out.push(View {
                    seq: out.len() as u64 + 1,
                    agent: 0,
                    trial,
                    step,
                    before: centre(cells[i % cells.len()]),
                    after: centre(cells[(i + 1) % cells.len()]),
                    ..Default::default()
                });
            }
        }
        out
    }

    #[test]
    fn a_replay_opens_for_one_run_and_serves_only_its_samples() {
        use crate::record::Recorder;
        let dir = std::env::temp_dir().join(format!("affect-proc-open-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("noisy-3-runs.jsonl");
        let _ = std::fs::remove_file(&path);
        let mut c = Config::default();
        c.affect.source = "noisy-oracle".parse().unwrap();
        c.affect.miss_probability = 0.25;
        c.affect.error_probability = 0.25;
        c.affect.delay_steps = 2;
        let views = walk(&c, 3, 60);
        let live = LiveOptions::default();
        let mut rec =
            Recorder::create(open_source(&c, 0, &live).unwrap(), &path, "noisy-oracle", 0).unwrap();
        let mut answers = Vec::new();
        for run in 0..3 {
            if run > 0 {
                rec.replace(open_source(&c, run, &live).unwrap(), run);
            }
            answers.push(views.iter().map(|v| rec.observe(v)).collect::<Vec<_>>());
        }
        drop(rec);
        assert!(answers[0].iter().any(Option::is_some));
        assert!(answers[0].iter().any(Option::is_none));
        assert_ne!(answers[0], answers[1]);
        assert_ne!(answers[1], answers[2]);

        c.affect.source = format!("replay:{}", path.display()).parse().unwrap();
        let mut opener = SourceOpener::for_config(&c);
        for run in [1, 2, 0] {
            let mut each = open_source(&c, run, &live).unwrap();
            let mut shared = opener.open(&c, run, &live).unwrap();
            assert_eq!(each.kind(), SourceKind::Replay);
            for (i, v) in views.iter().enumerate() {
                let want = answers[run as usize][i];
                assert_eq!(each.observe(v), want, "run {run}, view {i}");
                assert_eq!(shared.observe(v), want, "run {run}, view {i} (shared)");
            }
        }
        // The opener read the file once; a removed file no longer matters to it.
        std::fs::remove_file(&path).unwrap();
        assert!(opener.open(&c, 1, &live).is_ok());
        assert!(open_source(&c, 1, &live).is_err());
    }

    #[test]
    fn sources_can_move_to_another_thread() {
        fn send<T: Send>(_: &T) {}
        let o = open_source(&Config::default(), 0, &LiveOptions::default()).unwrap();
        send(&o);
    }
}
