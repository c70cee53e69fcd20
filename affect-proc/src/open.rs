//! Opening the source a spec names, with everything it needs from the experiment
//! config: the oracle's map and cell size, the noisy tutor's parameters and seed.

use crate::live::{LiveError, LiveOptions, LiveSource};
use crate::noisy::{NoiseParams, NoisyError, NoisyOracle};
use crate::oracle::Oracle;
use crate::replay::{Replay, ReplayError};
use crate::source::AffectSource;
use crate::spec::{SourceSpec, SpecError};
use affectrl_shared::config::{Config, ConfigError};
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

/// The scripted oracle for the config's map.
pub fn oracle(config: &Config) -> Result<Oracle, ConfigError> {
    Ok(Oracle::new(config.map()?, config.world.cell_size))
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
    fn sources_can_move_to_another_thread() {
        fn send<T: Send>(_: &T) {}
        let o = open_source(&Config::default(), 0, &LiveOptions::default()).unwrap();
        send(&o);
    }
}
