//! One run: per config a random checkpoint (or the given one), the candle side, the PyTorch side
//! on the same folder, inputs and noise, the comparison of what both computed, the report.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use candle_core::{DType, Device};
use clap::{Parser, ValueEnum};
use policy_model::{PolicyConfig, checkpoint, unet};

use crate::CHUNK_BUDGET_MS;
use crate::candle_side;
use crate::inputs::Inputs;
use crate::report::{BenchReport, Check, ConfigResult, Parameters, Side};
use crate::stats::Agreement;
use crate::torch_side::{TorchSide, Unavailable};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Model {
    Tiny,
    MimicOne,
}

/// Where both sides run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DeviceKind {
    Cpu,
    /// GPU 0 (candle needs a build with `--features cuda`; torch its CUDA build).
    Cuda,
}

impl DeviceKind {
    pub fn name(self) -> &'static str {
        match self {
            DeviceKind::Cpu => "cpu",
            DeviceKind::Cuda => "cuda",
        }
    }

    /// The candle device, or a sentence that says why there is none.
    pub fn open(self) -> Result<Device> {
        match self {
            DeviceKind::Cpu => Ok(Device::Cpu),
            DeviceKind::Cuda => Device::new_cuda(0).map_err(|e| {
                let hint = if cfg!(feature = "cuda") {
                    "is there an NVIDIA GPU, its driver (libcuda.so.1) and the CUDA 13 libraries?"
                } else {
                    "this policy-bench was built without its `cuda` feature (tools/cuda/build.sh \
                     builds one with it)"
                };
                anyhow::anyhow!("--device cuda: cannot open CUDA device 0 ({e}); {hint}")
            }),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Dtype {
    F32,
    Bf16,
    F16,
}

impl Dtype {
    fn candle(self) -> DType {
        match self {
            Dtype::F32 => DType::F32,
            Dtype::Bf16 => DType::BF16,
            Dtype::F16 => DType::F16,
        }
    }
    fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "f32",
            Dtype::Bf16 => "bf16",
            Dtype::F16 => "f16",
        }
    }
    /// Largest `max |diff| / max(1, max |ref|)` against the f32 reference. f32: summation order
    /// only; half precision: 8 (bf16) or 11 (f16) mantissa bits through every layer.
    fn tolerance(self) -> f64 {
        match self {
            Dtype::F32 => 1e-3,
            Dtype::Bf16 | Dtype::F16 => 1e-1,
        }
    }
}

#[derive(Parser, Debug, Clone)]
#[command(
    about = "Inference time of the candle policy against the PyTorch reference, same weights and threads"
)]
pub struct Options {
    /// Configs to benchmark, each on a random checkpoint written for this run.
    #[arg(long, value_delimiter = ',', default_values_t = [Model::Tiny, Model::MimicOne], value_enum)]
    pub models: Vec<Model>,
    /// Benchmark this checkpoint folder instead (config.json + model.safetensors + normalization.json).
    #[arg(long, conflicts_with = "models")]
    pub checkpoint: Option<PathBuf>,
    /// Threads of each side (candle's pool, torch's intra-op threads).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Timed repetitions of every case on each side.
    #[arg(long, default_value_t = 10)]
    pub reps: usize,
    /// Untimed repetitions before them.
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Where both sides run (cuda: GPU 0; the thread count then only sizes the CPU pools).
    #[arg(long, value_enum, default_value_t = DeviceKind::Cpu)]
    pub device: DeviceKind,
    /// Weight and activation dtype of the candle side; the PyTorch side runs f32.
    #[arg(long, value_enum, default_value_t = Dtype::F32)]
    pub dtype: Dtype,
    /// Python interpreter with torch, transformers, diffusers and safetensors.
    #[arg(long, default_value = "python3")]
    pub python: PathBuf,
    /// The PyTorch side's script.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/torch_side.py"))]
    pub torch_script: PathBuf,
    /// Candle side only.
    #[arg(long)]
    pub no_torch: bool,
    /// OMP_WAIT_POLICY of the PyTorch side (unset: torch's default, whose spinning threads lose
    /// badly when other processes share the cores; PASSIVE sleeps instead).
    #[arg(long)]
    pub omp_wait_policy: Option<String>,
    /// Seed of the random checkpoints, the images, the state and the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where policy.json and policy.md go (the table is printed too).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/out"))]
    pub out: PathBuf,
    /// Keep the temporary folder (checkpoints, inputs, PyTorch outputs).
    #[arg(long)]
    pub keep: bool,
}

/// `$TMPDIR/policy-bench-<pid>[-<n>]` (n counts runs within one process), removed at the end
/// unless `--keep`.
struct WorkDir {
    path: PathBuf,
    keep: bool,
}

impl WorkDir {
    fn new(keep: bool) -> Result<Self> {
        static RUNS: AtomicUsize = AtomicUsize::new(0);
        let name = match RUNS.fetch_add(1, Ordering::Relaxed) {
            0 => format!("policy-bench-{}", std::process::id()),
            n => format!("policy-bench-{}-{n}", std::process::id()),
        };
        let path = std::env::temp_dir().join(name);
        std::fs::create_dir_all(&path).with_context(|| format!("creating {}", path.display()))?;
        Ok(Self { path, keep })
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        if self.keep {
            eprintln!("policy-bench: kept {}", self.path.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

/// The 1-minute load average as a side starts: on a shared machine, the other processes' share.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn parameters(cfg: &PolicyConfig) -> Parameters {
    let count =
        |v: Vec<(String, Vec<usize>)>| v.iter().map(|(_, s)| s.iter().product::<usize>()).sum();
    Parameters {
        vision: cfg.vision.num_parameters(),
        unet: count(unet::expected_tensors(
            &cfg.unet,
            cfg.action_dim,
            cfg.global_cond_dim(),
        )),
        total: checkpoint::parameter_count(cfg),
    }
}

fn bench_one(
    opts: &Options,
    dev: &Device,
    dir: &Path,
    work: &Path,
    torch: &Result<TorchSide, Unavailable>,
) -> Result<ConfigResult> {
    let ckpt =
        checkpoint::Checkpoint::open(dir).with_context(|| format!("opening {}", dir.display()))?;
    let cfg = ckpt.config.clone();
    let inputs = Inputs::new(&cfg, ckpt.normalizer.stats(), opts.seed + 100)?;
    drop(ckpt);
    let inputs_path = work.join(format!("{}-inputs.safetensors", cfg.name));
    inputs.save(&inputs_path)?;
    let steps = cfg.diffusion.num_inference_steps;

    eprintln!(
        "policy-bench: {}: candle {} on {} ...",
        cfg.name,
        opts.dtype.name(),
        opts.device.name()
    );
    let candle_load = load_average();
    let ours = candle_side::run(
        dir,
        dev,
        opts.dtype.candle(),
        &inputs,
        opts.warmup,
        opts.reps,
    )?;
    let mut result = ConfigResult {
        name: cfg.name.clone(),
        checkpoint: dir.display().to_string(),
        parameters: parameters(&cfg),
        denoising_steps: steps,
        candle: Side::new(ours.load_s, ours.timings_ns.clone(), candle_load),
        torch: None,
        torch_info: None,
        torch_unavailable: None,
        check: None,
    };
    let side = match torch {
        Ok(side) => side,
        Err(Unavailable(why)) => {
            result.torch_unavailable = Some(why.clone());
            return Ok(result);
        }
    };
    // The candle models are dropped by now: the two sides never hold memory or cores together.
    eprintln!(
        "policy-bench: {}: torch f32 on {} ...",
        cfg.name,
        opts.device.name()
    );
    let torch_load = load_average();
    let theirs = match side.run(dir, &inputs_path, work, opts.warmup, opts.reps)? {
        Ok(t) => t,
        Err(Unavailable(why)) => {
            result.torch_unavailable = Some(why);
            return Ok(result);
        }
    };
    let agree = |a: &[f32], b: &[f32], what: &str| {
        Agreement::of(a, b).map_err(|e| anyhow::anyhow!("{what}: candle has {e}"))
    };
    let tolerance = opts.dtype.tolerance();
    let embeddings = agree(&ours.embeddings, &theirs.embeddings, "embeddings")?;
    let eps = agree(&ours.eps, &theirs.eps, "first UNet output")?;
    let actions = agree(&ours.actions, &theirs.actions, "chunk")?;
    let ok = [&embeddings, &eps, &actions]
        .iter()
        .all(|a| a.within(tolerance));
    result.check = Some(Check {
        embeddings,
        eps,
        actions,
        tolerance,
        agree: ok,
    });
    result.torch = Some(Side::new(
        theirs.report.load_s.unwrap_or(f64::NAN),
        theirs.report.timings_ns.clone(),
        torch_load,
    ));
    let mut info = theirs.report;
    info.timings_ns.clear();
    result.torch_info = Some(info);
    Ok(result)
}

/// Runs everything, writes `policy.json` and `policy.md` to `opts.out`, and returns the report.
pub fn run(opts: &Options) -> Result<BenchReport> {
    if opts.threads == 0 || opts.reps == 0 {
        bail!("--threads and --reps must be at least 1");
    }
    // Before anything is written: without the device there is nothing to measure.
    let dev = opts.device.open()?;
    let work = WorkDir::new(opts.keep)?;
    let torch = if opts.no_torch {
        Err(Unavailable("--no-torch".into()))
    } else {
        let side = TorchSide {
            python: opts.python.clone(),
            script: opts.torch_script.clone(),
            threads: opts.threads,
            omp_wait_policy: opts.omp_wait_policy.clone(),
            device: opts.device.name().into(),
        };
        side.probe().map(|version| {
            eprintln!(
                "policy-bench: PyTorch {version} with {}",
                opts.python.display()
            );
            side
        })
    };
    if let Err(Unavailable(why)) = &torch {
        eprintln!("policy-bench: {why}; timing the candle side only");
    }
    let dirs: Vec<PathBuf> = match &opts.checkpoint {
        Some(d) => vec![d.clone()],
        None => {
            let mut dirs = Vec::new();
            for m in &opts.models {
                let cfg = match m {
                    Model::Tiny => PolicyConfig::tiny(),
                    Model::MimicOne => PolicyConfig::mimic_one(),
                };
                let dir = work.path.join(&cfg.name);
                eprintln!(
                    "policy-bench: writing a random {} checkpoint to {}",
                    cfg.name,
                    dir.display()
                );
                policy_model::write_random(&dir, &cfg, opts.seed)
                    .with_context(|| format!("writing {}", dir.display()))?;
                dirs.push(dir);
            }
            dirs
        }
    };
    let mut configs = Vec::new();
    for dir in &dirs {
        configs.push(bench_one(opts, &dev, dir, &work.path, &torch)?);
    }
    let report = BenchReport {
        device: opts.device.name().into(),
        threads: opts.threads,
        candle_dtype: opts.dtype.name().into(),
        torch_dtype: "f32".into(),
        warmup: opts.warmup,
        reps: opts.reps,
        chunk_budget_ms: CHUNK_BUDGET_MS,
        omp_wait_policy: opts.omp_wait_policy.clone(),
        cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
        machine: bench_machine::Machine::now(),
        configs,
    };
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    let json = opts.out.join("policy.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    let md = opts.out.join("policy.md");
    std::fs::write(&md, report.markdown()).with_context(|| format!("writing {}", md.display()))?;
    Ok(report)
}
