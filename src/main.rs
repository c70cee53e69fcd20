//! `affectrl`: the one command users type. Glue only: install the log subscriber,
//! parse the command line, run the command (`affectrl::cli`), and turn an error into
//! one line on stderr and exit status 2.

use clap::Parser;

/// Counts heap allocations (one relaxed atomic add each) for `affectrl bench`.
#[global_allocator]
static ALLOCATOR: affectrl_ipc::CountingAlloc = affectrl_ipc::CountingAlloc;

fn main() {
    affectrl_ipc::cli::init_tracing();
    let cli = affectrl::cli::Cli::parse();
    match affectrl::cli::execute(cli) {
        Ok(status) => std::process::exit(status),
        Err(e) => {
            affectrl_ipc::say!("affectrl: {e:#}");
            std::process::exit(2);
        }
    }
}
