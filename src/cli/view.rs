//! `affectrl view`: watch a running session in the terminal.

use super::ExitStatus;
use clap::Args;

#[derive(Args)]
pub struct ViewArgs {
    /// The session id (`affectrl run --session ID`, or the id `affectrl run` prints).
    #[arg(long)]
    pub session: String,
    /// The agent (world/agent pair) to watch.
    #[arg(long, default_value_t = 0)]
    pub agent: u32,
    /// Wait for the session to start instead of failing when it is not running.
    #[arg(long)]
    pub wait: bool,
    /// Redraws per second.
    #[arg(long, default_value_t = 20)]
    pub fps: u32,
    /// Print N frames as text to stdout instead of the terminal UI (ends early when the
    /// session ends).
    #[arg(long, value_name = "N")]
    pub frames: Option<u64>,
    /// Size of the text frames (--frames), COLSxROWS.
    #[arg(long, default_value = "80x24", value_parser = crate::view::parse_size)]
    pub size: (u16, u16),
}

/// `affectrl view --session ID`.
pub fn view(a: ViewArgs) -> anyhow::Result<ExitStatus> {
    crate::view::run(&crate::view::Options {
        session: a.session,
        agent: a.agent,
        wait: a.wait,
        fps: a.fps,
        frames: a.frames,
        size: a.size,
    })?;
    Ok(0)
}
