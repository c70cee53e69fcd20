//! Calibration probe: runs one run and prints, after chosen trials, the action
//! probabilities and network values at a few hand-picked poses of the map.
//! `cargo run --release --example probe -- CONFIG.toml [MAPFILE] [RUN]`

use affectrl::runs::experiment::LocalEnvironment;
use affectrl_shared::config::Config;
use affectrl_shared::{Heading, Pose};
use agent_proc::ExperimentLoop;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let mut config = Config::from_file(std::path::Path::new(&args[1]))?;
    if let Some(map) = args.get(2) {
        config.world.map = std::fs::read_to_string(map)?;
    }
    let run: u32 = args.get(3).map_or(0, |r| r.parse().unwrap());
    let setting = config.experiment.setting;
    let mut env = LocalEnvironment::new(&config, 1)?;
    let mut experiment = ExperimentLoop::new(&config, setting, &[run], 1);
    let map = config.map()?;
    let cs = config.world.cell_size;
    let (sx, sy) = map.start().centre(cs);
    let e = map.social_cells()[0];
    let (ex, ey) = e.centre(cs);
    let probes = [
        (
            "start west",
            Pose {
                x: sx,
                y: sy,
                heading: Heading::WEST,
            },
        ),
        (
            "start east(wall)",
            Pose {
                x: sx,
                y: sy,
                heading: Heading::EAST,
            },
        ),
        (
            "corr west",
            Pose {
                x: sx - 30.0,
                y: sy,
                heading: Heading::WEST,
            },
        ),
        (
            "E west(wall)",
            Pose {
                x: ex,
                y: ey,
                heading: Heading::WEST,
            },
        ),
        (
            "E south",
            Pose {
                x: ex,
                y: ey,
                heading: Heading::SOUTH,
            },
        ),
        (
            "below E south",
            Pose {
                x: ex,
                y: ey + 20.0,
                heading: Heading::SOUTH,
            },
        ),
    ];
    let show_at = [1u32, 2, 3, 5, 10, 20, 50, 100, 150, 200];
    // Step the one experiment loop; after a shown trial ends, inspect the learner (the
    // next trial has begun: probabilities use its β).
    let mut ended = None;
    while experiment
        .step(&mut env, &mut |d: &agent_proc::TrialDone| {
            ended = Some((d.trial, d.outcome.steps));
            Ok(())
        })
        .map_err(|e| anyhow::anyhow!("{e}"))?
    {
        let Some((trial, steps)) = ended.take() else {
            continue;
        };
        if show_at.contains(&trial) {
            println!("trial {trial}: {steps} steps");
            let Some(learner) = experiment.learner(0) else {
                break;
            };
            for (name, pose) in probes {
                let s = env.world(0).percept_at(pose);
                let p = learner.probabilities(&s);
                let v = learner.values(&s);
                println!(
                    "  {name:>16}: P [{}] V {:.3} Q [{}] N [{}]",
                    p.iter()
                        .map(|x| format!("{x:.2}"))
                        .collect::<Vec<_>>()
                        .join(" "),
                    v.v,
                    v.q.iter()
                        .map(|x| format!("{x:.2}"))
                        .collect::<Vec<_>>()
                        .join(" "),
                    v.n.iter()
                        .map(|x| format!("{x:.2}"))
                        .collect::<Vec<_>>()
                        .join(" "),
                );
            }
        }
    }
    Ok(())
}
