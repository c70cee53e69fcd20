//! `affectrl world percept` and `affectrl world show`: look at the world.

use super::overrides::read_map;
use super::ExitStatus;
use affectrl_shared::{Config, Heading, Pose};
use anyhow::Context;
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum WorldCommand {
    /// Print the 24 percept values at a pose as JSON (path, wall, food × 8 points).
    Percept {
        #[arg(long, allow_negative_numbers = true)]
        x: f32,
        #[arg(long, allow_negative_numbers = true)]
        y: f32,
        /// 0 east, 4 north, 8 west, 12 south.
        #[arg(long)]
        heading: u8,
        #[arg(long)]
        map: Option<PathBuf>,
    },
    /// Draw the map, and the agent if a pose is given.
    Show {
        #[arg(long)]
        map: Option<PathBuf>,
        #[arg(long, requires = "y", allow_negative_numbers = true)]
        x: Option<f32>,
        #[arg(long, requires = "x", allow_negative_numbers = true)]
        y: Option<f32>,
        #[arg(long, default_value_t = 8)]
        heading: u8,
    },
}

fn world_config(map: &Option<PathBuf>) -> anyhow::Result<Config> {
    let mut c = Config::default();
    if let Some(path) = map {
        c.world.map = read_map(path)?;
    }
    Ok(c)
}

fn heading(h: u8) -> anyhow::Result<Heading> {
    Heading::new(h).with_context(|| format!("--heading {h} is not in 0..=15"))
}

/// `affectrl world …`.
pub fn world(command: WorldCommand) -> anyhow::Result<ExitStatus> {
    match command {
        WorldCommand::Percept {
            x,
            y,
            heading: h,
            map,
        } => {
            let c = world_config(&map)?;
            let world = world_proc::World::new(&c.world)?;
            let v = world.percept_at(Pose {
                x,
                y,
                heading: heading(h)?,
            });
            println!("{}", serde_json::to_string(&v.to_vec())?);
        }
        WorldCommand::Show {
            map,
            x,
            y,
            heading: h,
        } => {
            let c = world_config(&map)?;
            let m = c.map()?;
            let pose = match (x, y) {
                (Some(x), Some(y)) => Pose {
                    x,
                    y,
                    heading: heading(h)?,
                },
                _ => {
                    let (x, y) = m.start().centre(c.world.cell_size);
                    Pose {
                        x,
                        y,
                        heading: heading(c.world.start_heading)?,
                    }
                }
            };
            print!(
                "{}",
                crate::view::show::draw(&m, Some(pose), c.world.cell_size)
            );
        }
    }
    Ok(0)
}
