//! Calibration probe: runs one run and prints, after chosen trials, the action
//! probabilities and network values at a few hand-picked poses of the map.
//! `cargo run --release --example probe -- CONFIG.toml [MAPFILE] [RUN]`

use affectrl::runs::experiment::RunState;
use affectrl_shared::config::Config;
use affectrl_shared::{Heading, Pose};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let mut config = Config::from_file(std::path::Path::new(&args[1]))?;
    if let Some(map) = args.get(2) {
        config.world.map = std::fs::read_to_string(map)?;
    }
    let run: u32 = args.get(3).map_or(0, |r| r.parse().unwrap());
    let setting = config.experiment.setting;
    let mut state = RunState::new(&config, setting, run)?;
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
    for trial in 1..=config.experiment.trials {
        let rec = state.run_trial(trial);
        if show_at.contains(&trial) {
            println!("trial {trial}: {} steps", rec.steps);
            for (name, pose) in probes {
                let s = state.world.percept_at(pose);
                let p = state.learner.probabilities(&s);
                let v = state.learner.values(&s);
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
