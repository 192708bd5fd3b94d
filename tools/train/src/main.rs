//! `train`: trains the station's diffusion policy on recorded episodes and writes checkpoint
//! folders that `policy-checkpoint check` accepts and `orchestrator swap` brings live.
//!
//! ```text
//! train --dataset DATASET --out runs/bread                   # a LeRobot v3.0 dataset
//! train --episodes recordings/episodes --out runs/bread      # the recorder's episodes (exported first)
//! train --dataset D --out runs/x --policy tiny --steps 200 --warmup-steps 20 --batch-size 8
//! train --dataset D --out runs/bread --resume runs/bread/checkpoints/005000
//! ```

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use candle_core::Device;
use clap::{Parser, ValueEnum};
use policy_model::{Checkpoint, PolicyConfig};
use train::config::TrainConfig;
use train::data::{TrainingSet, camera_keys};
use train::trainer::{DatasetInfo, LogEntry, Trainer};

#[derive(Clone, Copy, ValueEnum)]
enum DeviceArg {
    Cpu,
    Cuda,
}

#[derive(Parser)]
#[command(about = "Train the station's diffusion policy and write checkpoints the station loads")]
struct Args {
    /// A LeRobot v3.0 dataset of this station's layout (`dataset export` writes one).
    #[arg(
        long,
        conflicts_with = "episodes",
        required_unless_present = "episodes"
    )]
    dataset: Option<PathBuf>,
    /// The recorder's episode folder: its training data (labelled successes, not removed by a
    /// curator) is exported to OUT/dataset first, at 15 fps.
    #[arg(long)]
    episodes: Option<PathBuf>,
    /// Only this task's episodes (with --episodes).
    #[arg(long, requires = "episodes")]
    task: Option<String>,
    /// What the arm's poses are expressed in: `last_observed` (the recipe's), `absolute` or
    /// `first_commanded` (the paper's ablation); ignored with --resume (the run's config wins).
    #[arg(long, value_parser = parse_action_base)]
    action_base: Option<action_repr::ActionBase>,
    /// The run's folder: checkpoints/<step>/, log.jsonl.
    #[arg(long)]
    out: PathBuf,
    /// The policy: `tiny`, `mimic-one`, or a config.json (ignored with --init or --resume).
    #[arg(long, default_value = "mimic-one")]
    policy: String,
    /// Start from this checkpoint's weights and config (e.g. one with a pretrained CLIP tower).
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Initialise the vision tower from a Hugging Face CLIP safetensors file (`vision_model.*`;
    /// the text tower and projections in it are ignored), e.g. the pretrained ViT-B/16.
    #[arg(long, conflicts_with = "resume")]
    vision_weights: Option<PathBuf>,
    /// The trained policy's name (its config's `name`; the station shows it in the model id).
    #[arg(long)]
    name: Option<String>,
    /// Continue the run saved in this checkpoint folder (its config wins over the options).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Stop this invocation after this many steps (the run's schedule stays; resume later).
    #[arg(long)]
    stop_after: Option<u64>,
    #[arg(long)]
    steps: Option<u64>,
    #[arg(long)]
    epochs: Option<u64>,
    #[arg(long)]
    batch_size: Option<usize>,
    #[arg(long)]
    lr: Option<f64>,
    #[arg(long)]
    weight_decay: Option<f64>,
    #[arg(long)]
    warmup_steps: Option<u64>,
    /// Ship the trained weights instead of their EMA.
    #[arg(long)]
    no_ema: bool,
    #[arg(long)]
    grad_clip_norm: Option<f64>,
    /// Random crop of this fraction of each side (1: none).
    #[arg(long)]
    crop: Option<f64>,
    #[arg(long)]
    no_color_jitter: bool,
    #[arg(long)]
    val_fraction: Option<f64>,
    #[arg(long)]
    val_samples: Option<usize>,
    #[arg(long)]
    val_every: Option<u64>,
    #[arg(long)]
    save_every: Option<u64>,
    #[arg(long)]
    seed: Option<u64>,
    /// Networks computed in bf16 (weights, moments and EMA stay f32).
    #[arg(long)]
    bf16: bool,
    #[arg(long, value_enum, default_value = "cpu")]
    device: DeviceArg,
    /// Steps between log lines (and progress updates when not on a terminal).
    #[arg(long, default_value_t = 10)]
    log_every: u64,
}

impl Args {
    fn train_config(&self) -> TrainConfig {
        let mut c = TrainConfig::mimic_one();
        macro_rules! set {
            ($($field:ident),*) => { $( if let Some(v) = self.$field { c.$field = v; } )* };
        }
        set!(
            epochs,
            batch_size,
            lr,
            warmup_steps,
            crop,
            val_fraction,
            val_samples,
            val_every,
            save_every,
            seed
        );
        c.steps = self.steps.or(c.steps);
        if let Some(wd) = self.weight_decay {
            c.adamw.weight_decay = wd;
        }
        if self.no_ema {
            c.ema = None;
        }
        if let Some(g) = self.grad_clip_norm {
            c.grad_clip_norm = (g > 0.0).then_some(g);
        }
        if self.no_color_jitter {
            c.color_jitter = None;
        }
        c.bf16 = self.bf16;
        c
    }
}

fn device(d: DeviceArg) -> anyhow::Result<Device> {
    match d {
        DeviceArg::Cpu => Ok(Device::Cpu),
        DeviceArg::Cuda => {
            if !candle_core::utils::cuda_is_available() {
                bail!(
                    "--device cuda: this build has no CUDA support (build with `--features cuda`)"
                );
            }
            Device::new_cuda(0).context("--device cuda")
        }
    }
}

fn parse_action_base(name: &str) -> Result<action_repr::ActionBase, String> {
    action_repr::ActionBase::parse(name)
        .ok_or_else(|| format!("{name:?}: one of last_observed, absolute, first_commanded"))
}

fn policy_config(name: &str) -> anyhow::Result<PolicyConfig> {
    Ok(match name {
        "tiny" => PolicyConfig::tiny(),
        "mimic-one" => PolicyConfig::mimic_one(),
        path => PolicyConfig::from_file(Path::new(path))?,
    })
}

/// The dataset to read: the given one, or the recorder's training episodes exported once into
/// OUT/dataset (reused when it is there).
fn dataset_root(args: &Args) -> anyhow::Result<PathBuf> {
    if let Some(d) = &args.dataset {
        return Ok(d.clone());
    }
    let store_dir = args
        .episodes
        .as_ref()
        .expect("clap requires --dataset or --episodes");
    let root = args.out.join("dataset");
    if root.join("meta/info.json").exists() {
        eprintln!("using the export in {}", root.display());
        return Ok(root);
    }
    if !store_dir.is_dir() {
        bail!("--episodes {}: no such folder", store_dir.display());
    }
    let store = episode_store::Store::open(store_dir)
        .with_context(|| format!("--episodes {}", store_dir.display()))?;
    let chosen: Vec<_> = store
        .list()?
        .into_iter()
        .filter(dataset::is_training_data)
        .filter(|m| args.task.as_ref().is_none_or(|t| &m.task == t))
        .collect();
    if chosen.is_empty() {
        bail!(
            "{}: no training data{} (label episodes a success first)",
            store_dir.display(),
            args.task
                .as_ref()
                .map_or(String::new(), |t| format!(" for task {t}"))
        );
    }
    eprintln!("exporting {} episodes to {}", chosen.len(), root.display());
    dataset::export::export(
        &store,
        &chosen,
        &root,
        15,
        lerobot_dataset::VideoCodec::H264,
        |_, _, _| {},
    )
    .with_context(|| format!("exporting {} to {}", store_dir.display(), root.display()))?;
    Ok(root)
}

fn checkpoint_dir(out: &Path, step: u64) -> PathBuf {
    out.join("checkpoints").join(format!("{step:06}"))
}

/// The CPU runtime for a training run, before any thread or tensor exists. A step is thousands
/// of small tensor ops (tools/train-bench, perf on 2 cores):
/// - candle's pool workers spin 25000 rounds after each op before they sleep, taking the core the
///   main thread needs for the next op's set-up and for the batch's images; 500 keeps the wake-up
///   quick and gives the core back (`CANDLE_BARRIER_POOL_SPIN_LIMIT` set by the user wins);
/// - glibc serves every tensor over its mmap threshold with a fresh mapping and returns it at
///   free, page faults and TLB shootdowns each time; a high threshold keeps them in the heap.
fn tune_cpu_runtime() {
    if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
        // SAFETY: the first thing main does, before any other thread exists.
        unsafe { std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", "500") };
    }
    #[cfg(target_env = "gnu")]
    // SAFETY: mallopt only changes glibc's thresholds; no allocation is live across it that it
    // could invalidate.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 512 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

fn main() -> anyhow::Result<()> {
    tune_cpu_runtime();
    let args = Args::parse();
    let device = device(args.device)?;
    let root = dataset_root(&args)?;
    if !root.join("meta/info.json").is_file() {
        bail!(
            "--dataset {}: not a LeRobot dataset (no meta/info.json)",
            root.display()
        );
    }
    let source = root.display().to_string();

    // The policy (and so the cameras to load) comes from the resumed run, the init checkpoint
    // or the option.
    let resumed_policy = match &args.resume {
        Some(dir) => Some(
            PolicyConfig::from_file(&dir.join(policy_model::checkpoint::CONFIG_FILE))
                .with_context(|| format!("--resume {}", dir.display()))?,
        ),
        None => None,
    };
    let init = match &args.init {
        Some(dir) => {
            Some(Checkpoint::open(dir).with_context(|| format!("--init {}", dir.display()))?)
        }
        None => None,
    };
    let mut policy = match (&resumed_policy, &init) {
        (Some(p), _) => p.clone(),
        (None, Some(c)) => c.config.clone(),
        (None, None) => policy_config(&args.policy)?,
    };
    if resumed_policy.is_none()
        && let Some(base) = args.action_base
    {
        policy.action_base = base;
    }
    if resumed_policy.is_none() {
        policy.name = args
            .name
            .clone()
            .unwrap_or_else(|| format!("{}-trained", policy.name.trim_end_matches("-untrained")));
    }

    let load_start = Instant::now();
    let episodes = policy_samples::lerobot::load(&root, &camera_keys(&policy))
        .with_context(|| format!("reading {}", root.display()))?;
    let (mut trainer, data) = match &args.resume {
        Some(dir) => {
            // The saved config decides the crop and the split: read it before building the set.
            let path = dir.join(train::trainer::STATE_FILE);
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("--resume {}", dir.display()))?;
            let v: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
            let cfg: TrainConfig = serde_json::from_value(v["config"].clone())
                .with_context(|| format!("{}: `config`", path.display()))?;
            let data = TrainingSet::new(episodes, &policy, cfg.crop, cfg.val_fraction, cfg.seed)?;
            let t = Trainer::resume(dir, &data, &source, &device)?;
            (t, data)
        }
        None => {
            let cfg = args.train_config();
            cfg.validate()
                .map_err(|e| anyhow::anyhow!("options: {e}"))?;
            let data = TrainingSet::new(episodes, &policy, cfg.crop, cfg.val_fraction, cfg.seed)?;
            let mut weights = match &init {
                Some(c) => c.load_all(&device)?,
                None => policy_model::checkpoint::random_weights(&policy, cfg.seed)?,
            };
            if let Some(file) = &args.vision_weights {
                let clip = candle_core::safetensors::load(file, &Device::Cpu)
                    .with_context(|| format!("--vision-weights {}", file.display()))?;
                for (name, shape) in policy_model::checkpoint::vision_tensors(&policy) {
                    let t = clip.get(&name).with_context(|| {
                        format!("--vision-weights {}: no tensor `{name}` (a CLIP vision tower of the policy's vision config)", file.display())
                    })?;
                    if t.dims() != shape.as_slice() {
                        bail!(
                            "--vision-weights {}: `{name}` has shape {:?}, the policy's vision config builds {shape:?}",
                            file.display(),
                            t.dims()
                        );
                    }
                    weights.insert(name, t.to_dtype(candle_core::DType::F32)?);
                }
            }
            let info = DatasetInfo::of(&source, &data);
            let t = Trainer::new(cfg, policy, weights, &data, info, &device)?;
            (t, data)
        }
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}", args.out.display()))?;
    eprintln!(
        "{}: {} parameters; {} episodes ({} frames) in {:.1} s: {} training samples, {} held out ({} episodes); {} batches of {} an epoch; steps {}..{}",
        trainer.policy.name,
        trainer.parameter_count(),
        data.episodes.len(),
        trainer.dataset.frames,
        load_start.elapsed().as_secs_f64(),
        data.train.len(),
        data.val.len(),
        data.val_episodes.len(),
        trainer.steps_per_epoch,
        trainer.config.batch_size,
        trainer.step,
        trainer.total_steps
    );

    let log_path = args.out.join("log.jsonl");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("{}", log_path.display()))?;
    let end = match args.stop_after {
        Some(n) => (trainer.step + n).min(trainer.total_steps),
        None => trainer.total_steps,
    };
    let bar = indicatif::ProgressBar::new(trainer.total_steps);
    bar.set_position(trainer.step);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} {msg} eta {eta}",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    let terminal = std::io::stderr().is_terminal();
    let began = Instant::now();
    let first = trainer.step;
    let (mut window_loss, mut window_n) = (0f64, 0u64);
    while trainer.step < end {
        let s = trainer.train_step(&data)?;
        window_loss += s.loss;
        window_n += 1;
        let done = s.step - first;
        let rate = done as f64 / began.elapsed().as_secs_f64();
        let eta = (end - s.step) as f64 / rate.max(1e-9);
        let msg = format!("loss {:.4} lr {:.2e} {:.2} steps/s", s.loss, s.lr, rate);
        bar.set_position(s.step);
        bar.set_message(msg.clone());
        let last = s.step == end;
        let validate = s.step % trainer.config.val_every == 0 || last;
        let val_loss = if validate {
            trainer.validation_loss(&data)?
        } else {
            None
        };
        if s.step % args.log_every == 0 || validate || last {
            let entry = LogEntry {
                step: s.step,
                epoch: s.epoch,
                loss: window_loss / window_n as f64,
                lr: s.lr,
                grad_norm: s.grad_norm,
                val_loss,
            };
            writeln!(log, "{}", serde_json::to_string(&entry)?)?;
            trainer.history.push(entry);
            (window_loss, window_n) = (0.0, 0);
            let line = format!(
                "step {}/{} epoch {} {msg} eta {:.0} s{}",
                s.step,
                trainer.total_steps,
                s.epoch,
                eta,
                val_loss.map_or(String::new(), |v| format!(" val {v:.4}"))
            );
            if terminal {
                bar.println(line);
            } else {
                println!("{line}");
            }
        }
        if s.step % trainer.config.save_every == 0 || last {
            let dir = checkpoint_dir(&args.out, s.step);
            trainer.save(&dir, &data)?;
            let line = format!("saved {}", dir.display());
            if terminal {
                bar.println(line);
            } else {
                println!("{line}");
            }
        }
    }
    bar.finish_and_clear();
    println!(
        "{} steps in {:.1} s; checkpoint {}",
        trainer.step - first,
        began.elapsed().as_secs_f64(),
        checkpoint_dir(&args.out, trainer.step).display()
    );
    Ok(())
}
