//! Opening the source a spec names, with everything it needs from the experiment
//! config: the oracle's map and cell size, the noisy tutor's parameters and seed.

use crate::live::{LiveError, LiveOptions, LiveSource};
use crate::noisy::{NoiseParams, NoisyError, NoisyOracle};
use crate::oracle::Oracle;
use crate::replay::{Replay, ReplayError};
use crate::source::AffectSource;
use affectrl_shared::config::{Config, ConfigError};
use affectrl_shared::source_spec::{SourceSpec, SpecError};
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
}

/// Open `config.affect.source` for run `run` (the noisy tutor is seeded with
/// `run_seed(config.experiment.seed, run, Stream::Tutor)`); live sources start with
/// `live` and are used through `observe()` (the newest sample per step).
pub fn open_source(
    config: &Config,
    run: u32,
    live: &LiveOptions,
) -> Result<Box<dyn AffectSource + Send>, OpenError> {
    open_spec(
        &SourceSpec::parse(&config.affect.source)?,
        config,
        run,
        live,
    )
}

/// Open a parsed spec (see [`open_source`]).
pub fn open_spec(
    spec: &SourceSpec,
    config: &Config,
    run: u32,
    live: &LiveOptions,
) -> Result<Box<dyn AffectSource + Send>, OpenError> {
    Ok(match spec {
        SourceSpec::Oracle => Box::new(oracle(config)?),
        SourceSpec::NoisyOracle => Box::new(NoisyOracle::new(
            oracle(config)?,
            NoiseParams::from_config(&config.affect),
            config.experiment.seed,
            run,
        )?),
        SourceSpec::Replay(path) => Box::new(Replay::open(path)?),
        SourceSpec::Camera(_)
        | SourceSpec::Video(_)
        | SourceSpec::Images(_)
        | SourceSpec::Python(_) => Box::new(LiveSource::start(spec, live)?),
    })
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

    #[test]
    fn opens_the_configured_oracles_and_names_bad_specs() {
        let mut c = Config::default();
        let o = open_source(&c, 0, &LiveOptions::default()).unwrap();
        assert_eq!(o.kind(), SourceKind::Oracle);
        c.affect.source = "noisy-oracle".into();
        let n = open_source(&c, 3, &LiveOptions::default()).unwrap();
        assert_eq!(n.kind(), SourceKind::NoisyOracle);
        c.affect.source = "webcam".into();
        let e = open_source(&c, 0, &LiveOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.starts_with("affect source 'webcam': unknown kind"), "{e}");
        c.affect.source = "replay:/nonexistent/x.jsonl".into();
        let e = open_source(&c, 0, &LiveOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("replay file /nonexistent/x.jsonl"), "{e}");
    }

    #[test]
    fn the_oracle_follows_the_configured_rule() {
        use affectrl_shared::config::OracleRule;
        use affectrl_shared::messages::{PoseMsg, View};
        // Entering a social cell from a cell that is not G: neutral under the exit rule,
        // different under the potential rule; open_source must agree with Oracle::with_rule.
        let mut c = Config::default();
        let map = c.map().unwrap();
        let e = map.social_cells()[0];
        let size = c.world.cell_size;
        let centre = |p: affectrl_shared::CellPos| PoseMsg {
            x: (p.col as f32 + 0.5) * size,
            y: (p.row as f32 + 0.5) * size,
            heading: 0,
            _pad: [0; 3],
        };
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

    #[test]
    fn sources_can_move_to_another_thread() {
        fn send<T: Send>(_: &T) {}
        let o = open_source(&Config::default(), 0, &LiveOptions::default()).unwrap();
        send(&o);
    }
}
