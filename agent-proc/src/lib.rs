//! The learning agent of docs/model.md §5-§9: 24-H-1 MLPs on nalgebra static matrices (`mlp`), the
//! adapted Q-learning with topped targets, forward-propagation compensation and negation
//! networks (`agent`), and the annealing and social schedule (`schedule`). The
//! `agent-proc` binary drives it over iceoryx2; the one experiment loop
//! (`experiment_loop`) that every path runs lives here too, over an `Environment` trait.
//!
//! Not here: the world's dynamics or how affect is read; the agent sees percepts,
//! rewards and judgements only.

pub mod agent;
pub mod checkpoint;
pub mod drive;
pub mod experiment_loop;
pub mod hold;
pub mod mlp;
pub mod schedule;
mod simd;
mod stacked_nets;

pub use agent::{new_learner, Agent, Experience, Judgement, Learner, NetValues, StepReport};
pub use checkpoint::RunCheckpoint;
pub use experiment_loop::{
    run_interleaved, Environment, ExperimentLoop, LoopError, PausedRun, SlotAct, StepOutcome,
    TrialDone, TrialOutcome, TrialStart,
};
pub use schedule::{Schedule, SocialPhase};
