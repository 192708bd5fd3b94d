//! train-bench: one training step of the candle trainer against lerobot's PyTorch step, same
//! weights, batch size and thread count, in one run (see the crate's README).

mod candle_side;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};

use anyhow::{Context, Result, bail};
use candle_core::Device;
use clap::{Parser, ValueEnum};
use policy_bench::stats::Summary;
use policy_model::PolicyConfig;
use serde::Deserialize;
use train::trainer::StepTimes;

use crate::candle_side::{PolicyStep, UnetStep, write_inputs};

/// Exit status of `torch_side.py` when torch (or lerobot, transformers) is missing.
const EXIT_UNAVAILABLE: i32 = 3;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Model {
    Tiny,
    MimicOne,
}

impl Model {
    fn config(self) -> PolicyConfig {
        match self {
            Model::Tiny => PolicyConfig::tiny(),
            Model::MimicOne => PolicyConfig::mimic_one(),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Part {
    /// The whole policy: every image through the vision tower, the UNet, the update.
    Policy,
    /// The UNet alone on a given global conditioning.
    Unet,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum DeviceKind {
    Cpu,
    Cuda,
}

#[derive(Parser, Debug, Clone)]
#[command(
    about = "One training step of the candle trainer against lerobot's PyTorch step, same weights and threads"
)]
struct Options {
    #[arg(long, value_delimiter = ',', default_values_t = [Model::Tiny, Model::MimicOne], value_enum)]
    models: Vec<Model>,
    /// Batch sizes; one whose estimated memory exceeds what the machine has free is skipped.
    #[arg(long, value_delimiter = ',', default_values_t = [8, 64])]
    batch: Vec<usize>,
    #[arg(long, value_delimiter = ',', default_values_t = [Part::Policy, Part::Unet], value_enum)]
    parts: Vec<Part>,
    /// Threads of each side (candle's pool, torch's intra-op threads).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Timed steps of every case on each side.
    #[arg(long, default_value_t = 3)]
    reps: usize,
    /// Untimed steps before them.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    device: DeviceKind,
    /// Python interpreter with torch, lerobot, transformers, diffusers and safetensors.
    #[arg(long, default_value = "python3")]
    python: PathBuf,
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/torch_side.py"))]
    torch_script: PathBuf,
    /// Candle side only.
    #[arg(long)]
    no_torch: bool,
    /// OMP_WAIT_POLICY of the PyTorch side (unset: torch's default).
    #[arg(long)]
    omp_wait_policy: Option<String>,
    /// Seed of the random checkpoints, the frames and the draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Raw results (every sample in ns) as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Debug, Default, Deserialize, serde::Serialize)]
struct TorchReport {
    ok: bool,
    error: Option<String>,
    torch: Option<String>,
    threads: Option<usize>,
    device: Option<String>,
    attention: Option<String>,
    #[serde(default)]
    timings_ns: BTreeMap<String, Vec<u64>>,
    #[serde(default)]
    peak_rss_bytes: BTreeMap<String, u64>,
}

fn load1() -> f64 {
    bench_machine::Machine::now().load_average[0]
}

fn mem_available() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find_map(|l| l.strip_prefix("MemAvailable:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// Peak resident memory of this process so far (bytes).
fn peak_rss() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// An estimate of a candle policy step's memory (bytes). A graph that tracks gradients keeps
/// every intermediate tensor until the backward pass is done; per token and layer of the tower
/// that is, in floats: 19 hidden-wide (LayerNorm 1 twice, q/k/v with their bias add and the
/// head-major copy 9, attention output and its copy 2, out_proj with bias 2, fc2 with bias 2,
/// two residual adds), 3 intermediate-wide (fc1 with bias 2, QuickGELU 1) and 2 score rows per
/// head (scores, softmax). Besides: the pixels and their patches, and 7 f32 copies of the
/// parameters (variables, gradients, both moments, the EMA, the networks' fused copies, the
/// update's temporaries). The UNet's activations are small beside the tower's.
fn estimate_bytes(p: &PolicyConfig, batch: usize, params: usize) -> u64 {
    let v = &p.vision;
    let tokens = (v.image_size / v.patch_size).pow(2) + 1;
    let per_token =
        19 * v.hidden_size + 3 * v.intermediate_size + 2 * v.num_attention_heads * tokens;
    let images = batch * p.obs_horizon * p.cameras.len();
    let pixels = images * 2 * v.num_channels * v.image_size * v.image_size;
    let activations = images * v.num_hidden_layers * tokens * per_token + pixels;
    (activations as u64 + 7 * params as u64) * 4
}

fn gib(b: u64) -> f64 {
    b as f64 / (1u64 << 30) as f64
}

fn summary_cell(s: &Option<Summary>) -> String {
    match s {
        Some(s) => format!("{:.0} / {:.0} / {:.0}", s.p50_ms, s.p90_ms, s.max_ms),
        None => "-".into(),
    }
}

fn run_torch(
    o: &Options,
    dir: &Path,
    inputs: &Path,
    parts: &[Part],
) -> Result<std::result::Result<TorchReport, String>> {
    let json = dir.join("torch.json");
    let names: Vec<&str> = parts
        .iter()
        .map(|p| match p {
            Part::Policy => "policy",
            Part::Unet => "unet",
        })
        .collect();
    let mut c = Command::new(&o.python);
    let n = o.threads.to_string();
    c.arg(&o.torch_script)
        .args(["--threads", &n])
        .arg("--checkpoint")
        .arg(dir)
        .arg("--inputs")
        .arg(inputs)
        .args([
            "--reps",
            &o.reps.to_string(),
            "--warmup",
            &o.warmup.to_string(),
        ])
        .args(["--parts", &names.join(",")])
        .args([
            "--device",
            if o.device == DeviceKind::Cuda {
                "cuda"
            } else {
                "cpu"
            },
        ])
        .arg("--json")
        .arg(&json)
        .env("OMP_NUM_THREADS", &n)
        .env("MKL_NUM_THREADS", &n)
        .stdin(Stdio::null());
    match &o.omp_wait_policy {
        Some(p) => c.env("OMP_WAIT_POLICY", p),
        None => c.env_remove("OMP_WAIT_POLICY"),
    };
    let status = match c.status() {
        Ok(s) => s,
        Err(e) => return Ok(Err(format!("cannot start {} ({e})", o.python.display()))),
    };
    let report: Option<TorchReport> = std::fs::read_to_string(&json)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    if status.code() == Some(EXIT_UNAVAILABLE) {
        let why = report
            .and_then(|r| r.error)
            .unwrap_or_else(|| "no reason given".into());
        return Ok(Err(format!(
            "torch is not importable with {}: {why}",
            o.python.display()
        )));
    }
    if !status.success() {
        bail!(
            "{} {} failed ({status})",
            o.python.display(),
            o.torch_script.display()
        );
    }
    report
        .with_context(|| format!("{} missing or unreadable", json.display()))
        .map(Ok)
}

fn device(kind: DeviceKind) -> Result<Device> {
    match kind {
        DeviceKind::Cpu => Ok(Device::Cpu),
        #[cfg(feature = "cuda")]
        DeviceKind::Cuda => Ok(Device::new_cuda(0)?),
        #[cfg(not(feature = "cuda"))]
        DeviceKind::Cuda => bail!(
            "built without the `cuda` feature (cargo build --release -p train-bench --features cuda)"
        ),
    }
}

/// One (model, batch) case: both sides, printed as they finish.
fn run_case(
    o: &Options,
    model: Model,
    batch: usize,
    dev: &Device,
    out: &mut serde_json::Value,
) -> Result<()> {
    let policy = model.config();
    let params: usize = policy_model::checkpoint::vision_tensors(&policy)
        .into_iter()
        .chain(policy_model::checkpoint::head_tensors(&policy))
        .map(|(_, s)| s.iter().product::<usize>())
        .sum();
    let name = format!("{}, batch {batch}", policy.name);
    println!(
        "\n## {name} ({:.1} M parameters, {} images a step)",
        params as f64 / 1e6,
        batch * policy.obs_horizon * policy.cameras.len()
    );
    let need = estimate_bytes(&policy, batch, params);
    let free = mem_available();
    let mut parts = o.parts.clone();
    if o.parts.contains(&Part::Policy) {
        let fits = o.device != DeviceKind::Cpu || need + (2 << 30) <= free;
        println!(
            "a candle policy step is estimated at {:.1} GiB, the machine has {:.1} GiB available{}",
            gib(need),
            gib(free),
            if fits {
                ""
            } else {
                " (2 GiB kept free): the whole-policy step is skipped"
            }
        );
        if !fits {
            parts.retain(|&p| p != Part::Policy);
        }
    }
    if parts.is_empty() {
        out[&name] = serde_json::json!({"skipped": format!("estimated {:.1} GiB, {:.1} GiB available", gib(need), gib(free))});
        return Ok(());
    }

    let dir = std::env::temp_dir().join(format!(
        "train-bench-{}-{}-{batch}",
        std::process::id(),
        policy.name
    ));
    let _ = std::fs::remove_dir_all(&dir);
    policy_model::write_random(&dir, &policy, o.seed)?;
    let result = (|| -> Result<()> {
        let mut ps = PolicyStep::new(&dir, &policy, batch, o.seed, dev)?;
        let (inputs, gc) = ps.inputs(&policy, o.seed)?;
        let inputs_path = dir.join("batch.safetensors");
        write_inputs(&inputs_path, &inputs, &gc)?;

        let load_candle = load1();
        let mut candle: BTreeMap<&str, Vec<u64>> = BTreeMap::new();
        let mut phases: Vec<StepTimes> = Vec::new();
        let mut rss = BTreeMap::new();
        for part in &parts {
            match part {
                Part::Policy => {
                    for _ in 0..o.warmup {
                        ps.step()?;
                    }
                    for _ in 0..o.reps {
                        let (ns, t) = ps.step()?;
                        candle.entry("policy").or_default().push(ns);
                        phases.push(t);
                    }
                    rss.insert("policy", peak_rss());
                }
                Part::Unet => {
                    let mut us = UnetStep::new(&dir, &policy, &inputs, &gc, dev)?;
                    for _ in 0..o.warmup {
                        us.step()?;
                    }
                    for _ in 0..o.reps {
                        candle.entry("unet").or_default().push(us.step()?);
                    }
                    rss.insert("unet", peak_rss());
                }
            }
        }
        drop(ps);

        let load_torch = load1();
        let torch = if o.no_torch {
            Err("--no-torch".to_string())
        } else {
            run_torch(o, &dir, &inputs_path, &parts)?
        };
        println!(
            "load average (1 min) as candle started {load_candle:.2}, as torch started {load_torch:.2}"
        );
        if let Ok(t) = &torch {
            println!(
                "torch {} ({} threads, device {}, attention {})",
                t.torch.as_deref().unwrap_or("?"),
                t.threads.unwrap_or(0),
                t.device.as_deref().unwrap_or("?"),
                t.attention.as_deref().unwrap_or("?")
            );
        }
        println!(
            "\n| step | candle p50 / p90 / max ms | torch p50 / p90 / max ms | candle / torch (p50) | peak RSS candle / torch GiB |"
        );
        println!("|---|---|---|---|---|");
        for part in &parts {
            let key = match part {
                Part::Policy => "policy",
                Part::Unet => "unet",
            };
            let c = candle.get(key).and_then(|v| Summary::of(v));
            let t = torch
                .as_ref()
                .ok()
                .and_then(|t| t.timings_ns.get(key))
                .and_then(|v| Summary::of(v));
            let ratio = match (&c, &t) {
                (Some(c), Some(t)) => format!("{:.2}x", c.p50_ms / t.p50_ms),
                _ => "-".into(),
            };
            let trss = torch
                .as_ref()
                .ok()
                .and_then(|t| t.peak_rss_bytes.get(key).copied());
            println!(
                "| {} | {} | {} | {ratio} | {:.1} / {} |",
                match part {
                    Part::Policy => "whole policy",
                    Part::Unet => "UNet only",
                },
                summary_cell(&c),
                summary_cell(&t),
                gib(rss[key]),
                trss.map_or("-".into(), |b| format!("{:.1}", gib(b)))
            );
        }
        if let Err(why) = &torch {
            println!("\nno PyTorch side: {why}");
        }
        if !phases.is_empty() {
            let cols: [(&str, fn(&StepTimes) -> std::time::Duration); 5] = [
                ("batch assembly", |t| t.batch),
                ("network rebuild", |t| t.rebuild),
                ("forward (loss read back)", |t| t.forward),
                ("backward", |t| t.backward),
                ("clip + AdamW + EMA", |t| t.update),
            ];
            let p50s: Vec<f64> = cols
                .iter()
                .map(|(_, f)| {
                    let ns: Vec<u64> = phases.iter().map(|t| f(t).as_nanos() as u64).collect();
                    Summary::of(&ns).map_or(0.0, |s| s.p50_ms)
                })
                .collect();
            let sum: f64 = p50s.iter().sum();
            println!(
                "\ncandle whole-policy step by phase (p50 of {} steps; share of their sum {sum:.0} ms):\n",
                phases.len()
            );
            println!("| phase | p50 ms | share |");
            println!("|---|---|---|");
            for ((label, _), p) in cols.iter().zip(&p50s) {
                println!("| {label} | {p:.0} | {:.0} % |", 100.0 * p / sum);
            }
        }
        out[&name] = serde_json::json!({
            "load_candle": load_candle,
            "load_torch": load_torch,
            "candle_ns": candle,
            "candle_phases_ns": phases.iter().map(|t| [t.batch, t.rebuild, t.forward, t.backward, t.update].map(|d| d.as_nanos() as u64)).collect::<Vec<_>>(),
            "torch": torch.as_ref().ok(),
        });
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn run(o: &Options) -> Result<()> {
    let dev = device(o.device)?;
    println!("{}", bench_machine::Machine::now());
    println!(
        "train-bench: device {:?}, {} threads each side, {} warm-up + {} timed steps, OMP_WAIT_POLICY {}",
        o.device,
        o.threads,
        o.warmup,
        o.reps,
        o.omp_wait_policy.as_deref().unwrap_or("unset")
    );
    let mut out = serde_json::json!({"machine": bench_machine::Machine::now()});
    for &model in &o.models {
        for &batch in &o.batch {
            run_case(o, model, batch, &dev, &mut out)
                .with_context(|| format!("{model:?} at batch {batch}"))?;
        }
    }
    if let Some(path) = &o.json {
        std::fs::write(path, serde_json::to_string_pretty(&out)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    let o = Options::parse();
    // candle sizes its thread pools from these on first use; nothing has run yet.
    // SAFETY: single-threaded here, before any pool or other thread exists.
    unsafe {
        std::env::set_var("RAYON_NUM_THREADS", o.threads.to_string());
        std::env::set_var("CANDLE_NUM_THREADS", o.threads.to_string());
    }
    match run(&o) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("train-bench: {e:#}");
            ExitCode::FAILURE
        }
    }
}
