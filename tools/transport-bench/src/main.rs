//! transport-bench: one-way latency of our typed iceoryx2 layer, raw iceoryx2 and a copying Unix
//! socket, side by side in one run, sender and receiver in two processes on two cores.

mod bench;
mod child;
mod proto;
mod raw;
mod report;
mod transport;
mod typed;
mod uds;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use iceoryx2::prelude::*;
use iceoryx2::service::ipc::Service;
use station_ipc::{Ipc, IpcSettings};
use std::path::{Path as StdPath, PathBuf};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    about = "One-way latency: typed station_ipc layer vs raw iceoryx2 vs a copying Unix socket"
)]
pub struct Args {
    /// Where transport.json, transport.md and transport.svg go.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/out"))]
    out: PathBuf,
    /// Seconds of each transport at each point, per round.
    #[arg(long)]
    seconds: Option<f64>,
    /// Rounds over the whole sweep (each point's p50 for the ratios is the median of rounds).
    #[arg(long)]
    rounds: Option<usize>,
    /// Smoke run of about 30 s.
    #[arg(long)]
    quick: bool,
    /// Leave the CPUs' idle states alone. By default the run holds /dev/cpu_dma_latency at 0 us,
    /// as the station's real-time services do, so a core that waits for the next 1 kHz message
    /// does not sleep deeply (a VM's idle exit alone costs microseconds).
    #[arg(long)]
    no_latency_hold: bool,
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// The receiver child (the binary re-executes itself).
    #[command(name = "__receiver", hide = true)]
    Receiver {
        #[arg(long)]
        prefix: String,
        #[arg(long)]
        root: PathBuf,
        #[arg(long)]
        cpu: usize,
    },
}

/// The station's config file, when it has content; else iceoryx2's defaults.
const CONFIG_FILE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/iceoryx2.toml");

/// iceoryx2 config with our own prefix and root, so no other process's files are touched.
pub fn bench_config(prefix: &str, root: &StdPath) -> Result<Config> {
    let file = PathBuf::from(CONFIG_FILE);
    if std::fs::metadata(&file).is_ok_and(|m| m.len() > 0) {
        return Ok(station_ipc::load_config(&IpcSettings {
            config_file: file,
            prefix: prefix.into(),
            root: root.into(),
        })?);
    }
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).map_err(transport::iox("prefix"))?;
    let root = root.to_str().context("root is not UTF-8")?;
    config
        .global
        .set_root_path(&Path::new(root.as_bytes()).map_err(transport::iox("root"))?);
    Ok(config)
}

/// A process's two nodes: one behind our typed layer, one used raw.
pub struct Nodes {
    pub ipc: Ipc,
    pub raw: Node<Service>,
}

impl Nodes {
    pub fn open(prefix: &str, root: &StdPath, role: &str) -> Result<Self> {
        let config = bench_config(prefix, root)?;
        let ipc = Ipc::with_config(&format!("bench-{role}-typed"), &config)?;
        let raw = NodeBuilder::new()
            .name(
                &NodeName::new(&format!("bench-{role}-raw"))
                    .map_err(transport::iox("node name"))?,
            )
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Service>()
            .map_err(transport::iox("create node"))?;
        Ok(Self { ipc, raw })
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    let result = match &args.cmd {
        Some(Cmd::Receiver { prefix, root, cpu }) => child::run(prefix, root, *cpu),
        None => bench::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
