//! `orchestrator up|down|status [station.toml]`: runs, stops and shows a station.

use clap::{Parser, Subcommand};
use orchestrator::{down, status, supervisor};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "orchestrator",
    about = "Starts, watches, restarts and stops the station's processes"
)]
struct Cli {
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
    /// Print each service's pid, state, uptime, restarts, rate, latency, memory and last error.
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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Up { station } => supervisor::up(&station),
        Command::Down { station } => down::down(&station),
        Command::Status {
            station,
            topics: false,
            ..
        } => status::print_status(&station),
        Command::Status {
            station,
            topics: true,
            window,
        } => status::print_topics(&station, window),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("orchestrator: {e:#}");
            ExitCode::FAILURE
        }
    }
}
