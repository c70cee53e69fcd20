//! Choosing an affect source from `affect.source` for the in-process path.

use affect_proc::AffectSource;
use affectrl_shared::config::Config;

/// The source named by the config, for run `run`.
pub fn in_process_source(config: &Config, _run: u32) -> anyhow::Result<Box<dyn AffectSource>> {
    match config.affect.source.as_str() {
        "oracle" => Ok(Box::new(crate::experiment::oracle_for(config)?)),
        other => anyhow::bail!("affect source {other:?} cannot run in-process (use `oracle`)"),
    }
}
