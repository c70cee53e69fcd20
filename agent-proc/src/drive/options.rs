//! What the agent process is asked to do, and how its agents are dealt to learner
//! threads ([`split_groups`]).

use crate::checkpoint::CheckpointFiles;
use affectrl_ipc::{self as ipc, WaitMode};
use affectrl_shared::config::Setting;
use std::time::Duration;

/// Options of the agent process.
#[derive(Debug, Clone)]
pub struct DriveOptions {
    /// The pair's first agent (names its services and nodes).
    pub agent: u32,
    /// The pair's agents, `agent..agent + agents`: the slots of its experiment loop.
    pub agents: u32,
    /// The runs the pair plays; each free slot takes the next.
    pub runs: Vec<u32>,
    pub wait: WaitMode,
    /// Longest wait for the answer to a crossing view.
    pub affect_timeout: Duration,
    /// Longest wait for the world, the launcher and the affect process at the start.
    pub connect_timeout: Duration,
    /// Start even if no launcher subscribes to the results (records are then lost).
    pub without_results: bool,
    /// Subscribers to the results besides the launcher to wait for before the first
    /// step (clients that must not miss one); 0 starts at once.
    pub hold_for_clients: u32,
    /// Learner threads: the pair's agents are split into this many groups (at most one
    /// per agent), each stepped and learned on its own thread with its own node and
    /// step client, against the pair's one world process.
    pub threads: u32,
    /// Each learner thread steps its agents in two halves that take turns, so that the
    /// world steps one half while the thread learns the other (a group of one agent
    /// has one half).
    pub overlap: bool,
    /// Settings that play the same runs (each of `runs` in every one): their first
    /// `shared_trials` trials are played once, in the config's setting (the lead), and
    /// recorded under each; then each setting plays the rest from a copy of the learner
    /// (`PausedRun::fork`). Empty: the config's setting alone.
    pub share: Vec<Setting>,
    pub shared_trials: u32,
    /// A restarted pair of a session whose settings share trials: instead of sharing,
    /// play each of these settings' runs whole (each from its checkpoint, else its
    /// first trial), one setting after the other. The runs are among `runs`.
    pub alone: Vec<(Setting, Vec<u32>)>,
    /// Checkpoints within the runs: each run goes on from its checkpoint if it has one
    /// (not the shared trials of `share`, which start afresh), and every `every` trials
    /// its state is written as a pending checkpoint for the launcher to take once the
    /// trial's row is on disk (in the shared trials, one per shared setting).
    pub checkpoints: Option<CheckpointFiles>,
}

/// The most learner threads an agent process runs (clients of one step service).
pub const MAX_LEARNER_THREADS: u32 = ipc::MAX_STEP_CLIENTS as u32 / 2;

/// One learner thread's share of a pair: agents `first..first + count` and the runs
/// they play.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Group {
    pub first: u32,
    pub count: u32,
    pub runs: Vec<u32>,
}

/// Split agents `first..first + count` into `threads` contiguous groups of near-equal
/// size (at most one per agent), and deal `runs` to them in order, each group taking
/// as many in turn as it has agents, so that the groups finish together.
pub fn split_groups(first: u32, count: u32, threads: u32, runs: &[u32]) -> Vec<Group> {
    let count = count.max(1);
    let threads = threads.clamp(1, count);
    let mut groups = Vec::with_capacity(threads as usize);
    let mut next = first;
    for t in 0..threads {
        let size = count / threads + u32::from(t < count % threads);
        groups.push(Group {
            first: next,
            count: size,
            runs: Vec::new(),
        });
        next += size;
    }
    let mut dealt = runs.iter().copied();
    'deal: loop {
        for g in groups.iter_mut() {
            for _ in 0..g.count {
                match dealt.next() {
                    Some(r) => g.runs.push(r),
                    None => break 'deal,
                }
            }
        }
    }
    groups
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(groups: &[Group]) -> Vec<(u32, u32, Vec<u32>)> {
        groups
            .iter()
            .map(|g| (g.first, g.count, g.runs.clone()))
            .collect()
    }

    #[test]
    fn the_agents_split_into_contiguous_groups_and_the_runs_follow_their_sizes() {
        let runs: Vec<u32> = (0..7).collect();
        // One thread: everything as before.
        assert_eq!(
            shape(&split_groups(4, 3, 1, &runs)),
            vec![(4, 3, runs.clone())]
        );
        // Three agents on two threads: 2 + 1 agents, runs dealt 2 : 1.
        assert_eq!(
            shape(&split_groups(0, 3, 2, &runs)),
            vec![(0, 2, vec![0, 1, 3, 4, 6]), (2, 1, vec![2, 5])]
        );
        // More threads than agents: one per agent.
        let g = split_groups(8, 2, 5, &[1, 2, 3]);
        assert_eq!(shape(&g), vec![(8, 1, vec![1, 3]), (9, 1, vec![2])]);
        // Fewer runs than agents: every run is played once, some groups get none.
        let g = split_groups(0, 4, 2, &[5]);
        assert_eq!(shape(&g), vec![(0, 2, vec![5]), (2, 2, vec![])]);
    }
}
