//! `orchestrator up|down|status|graph [station.toml]`: runs, stops, shows and draws a station;
//! `orchestrator swap <service> <checkpoint>` hot-swaps its policy.

use clap::{Parser, Subcommand};
use orchestrator::{down, graph, status, supervisor, swap};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "orchestrator",
    about = "Starts, watches, restarts and stops the station's processes"
)]
struct Cli {
    /// A TOML file of the station file's shape whose keys replace the station file's (a
    /// `[station]` key, or a whole key of the `[[service]]` entry it names, such as its role
    /// table): run a station file with other settings without editing it. Give the same overlay
    /// to every command of one station.
    #[arg(long, global = true, value_name = "OVERLAY_TOML")]
    overlay: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate the station file, clean what dead processes left, start every service in
    /// dependency order and supervise them until Ctrl-C or `orchestrator down`.
    Up {
        #[arg(default_value = "configs/station.toml")]
        station: PathBuf,
    },
    /// Stop a running station: services in reverse order, SIGTERM then SIGKILL.
    Down {
        #[arg(default_value = "configs/station.toml")]
        station: PathBuf,
    },
    /// Print each service's pid, state, uptime, restarts, rate, latency, deadline misses, memory
    /// and last error.
    Status {
        #[arg(default_value = "configs/station.toml")]
        station: PathBuf,
        /// Show each topic's rate, age of the last sample and drops instead.
        #[arg(long)]
        topics: bool,
        /// How long to watch the topics, in seconds.
        #[arg(long, default_value_t = 1.0)]
        window: f64,
    },
    /// Check the station's data-flow graph, print it (each service: role, what it publishes to
    /// whom, what it reads from whom) and write it as Graphviz DOT and SVG.
    Graph {
        #[arg(default_value = "configs/station.toml")]
        station: PathBuf,
        /// Where the picture goes: `<out>.dot` and `<out>.svg` (default: beside the station
        /// file, named after it, `station.graph.dot` / `.svg`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Hot-swap a policy service to another checkpoint without stopping control: start a new
    /// instance beside the live one, wait until it is ready (and compare it in shadow), switch the
    /// executor at a chunk boundary, stop the old one. On any failure the old one stays live.
    Swap {
        /// The policy service (one with a `[service.policy]` table).
        service: String,
        /// The checkpoint directory (relative to the current directory).
        checkpoint: PathBuf,
        /// Compare this many pairs of chunks (same request) of both instances before switching,
        /// and print their divergence.
        #[arg(long, default_value_t = 0)]
        shadow: u32,
        /// Limit of each wait: ready, shadow, executor switch (default: the station's ready timeout).
        #[arg(long)]
        timeout_s: Option<f64>,
        #[arg(long, default_value = "configs/station.toml")]
        station: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let overlay = cli.overlay.as_deref();
    let result = match cli.command {
        Command::Up { station } => supervisor::up(&station, overlay),
        Command::Down { station } => down::down(&station, overlay),
        Command::Graph { station, out } => graph::graph(&station, overlay, out.as_deref()),
        Command::Status {
            station,
            topics: false,
            ..
        } => status::print_status(&station, overlay),
        Command::Status {
            station,
            topics: true,
            window,
        } => status::print_topics(&station, overlay, window),
        Command::Swap {
            service,
            checkpoint,
            shadow,
            timeout_s,
            station,
        } => match timeout_s.map(std::time::Duration::try_from_secs_f64) {
            Some(Err(_)) => Err(anyhow::anyhow!(
                "--timeout-s must be a positive number of seconds"
            )),
            timeout => swap::swap(&swap::SwapArgs {
                station,
                overlay: cli.overlay.clone(),
                service,
                checkpoint,
                shadow_pairs: shadow,
                timeout: timeout.and_then(Result::ok),
            }),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("orchestrator: {e:#}");
            ExitCode::FAILURE
        }
    }
}
