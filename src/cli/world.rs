//! `affectrl world percept` and `affectrl world show`: look at the world.

use super::overrides::ConfigArgs;
use super::ExitStatus;
use affectrl_shared::config::Preset;
use affectrl_shared::{Config, Heading, Pose};
use anyhow::Context;
use clap::{Args, Subcommand};
use std::path::PathBuf;

/// Which world to look at: the world section of a config file or preset, and a map.
#[derive(Args)]
pub struct WorldArgs {
    /// A TOML config file whose [world] section is used (default: the calibrated preset).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Start from a named preset: calibrated (default) or chapter-literal.
    #[arg(long, value_enum)]
    preset: Option<Preset>,
    /// A map file in the text format (overrides world.map).
    #[arg(long)]
    map: Option<PathBuf>,
}

impl WorldArgs {
    fn config(&self) -> anyhow::Result<Config> {
        let args = ConfigArgs {
            config: self.config.clone(),
            preset: self.preset,
            map: self.map.clone(),
            ..ConfigArgs::default()
        };
        Ok(args.load()?)
    }
}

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
        #[command(flatten)]
        world: WorldArgs,
    },
    /// Draw the map, and the agent if a pose is given.
    Show {
        #[command(flatten)]
        world: WorldArgs,
        #[arg(long, requires = "y", allow_negative_numbers = true)]
        x: Option<f32>,
        #[arg(long, requires = "x", allow_negative_numbers = true)]
        y: Option<f32>,
        #[arg(long, default_value_t = 8)]
        heading: u8,
    },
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
            world,
        } => {
            let c = world.config()?;
            let world = world_proc::World::new(&c.world)?;
            let v = world.percept_at(Pose {
                x,
                y,
                heading: heading(h)?,
            });
            println!("{}", serde_json::to_string(&v.to_vec())?);
        }
        WorldCommand::Show {
            world,
            x,
            y,
            heading: h,
        } => {
            let c = world.config()?;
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
