//! Makes and checks policy checkpoint folders.
//!
//! ```text
//! policy-checkpoint init --config tiny --seed 1 --out /tmp/ckpt   # random, untrained
//! policy-checkpoint check configs/policies/tiny-untrained          # load, validate, warm up
//! policy-checkpoint import-lerobot LEROBOT_DIR --out CKPT           # lerobot DiffusionPolicy -> ours
//! policy-checkpoint export-lerobot CKPT --out LEROBOT_DIR           # ours -> lerobot
//! ```
//!
//! The lerobot side is a lerobot 0.4.4 `DiffusionPolicy` folder with the CLIP encoder replacement
//! (`policy_model::lerobot`'s docs).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use candle_core::{DType, Device};
use clap::{Parser, Subcommand, ValueEnum};
use policy_model::lerobot::{self, ExportOptions, ImportOptions};
use policy_model::{Checkpoint, DiffusionPolicy, PolicyConfig, write_random};

#[derive(Parser)]
#[command(about = "Make and check policy checkpoint folders")]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum Preset {
    Tiny,
    MimicOne,
}

#[derive(Clone, Copy, ValueEnum)]
enum Precision {
    F32,
    F16,
    Bf16,
}

#[derive(Subcommand)]
enum Command {
    /// Write a random, untrained checkpoint (config name "<preset>-untrained").
    Init {
        #[arg(long, value_enum)]
        config: Preset,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// Replace files in an existing folder.
        #[arg(long)]
        force: bool,
    },
    /// Load and validate a checkpoint, scan its weights for NaN/inf, run warm-up inferences.
    Check {
        dir: PathBuf,
        #[arg(long, default_value_t = 3)]
        rounds: usize,
        #[arg(long, value_enum, default_value = "f32")]
        dtype: Precision,
    },
    /// Convert a lerobot DiffusionPolicy folder (save_pretrained + its processors) to ours.
    ImportLerobot {
        dir: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// A Hugging Face CLIP safetensors file supplying the vision tower, for a checkpoint
        /// without one.
        #[arg(long)]
        vision: Option<PathBuf>,
        /// The tower's Hugging Face config JSON (default: DIR/clip_vision_config.json).
        #[arg(long)]
        vision_config: Option<PathBuf>,
        /// The config's name (default: lerobot-<folder name>).
        #[arg(long)]
        name: Option<String>,
        /// Replace files in an existing folder.
        #[arg(long)]
        force: bool,
    },
    /// Convert one of our checkpoints to a lerobot DiffusionPolicy folder.
    ExportLerobot {
        ckpt: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// lerobot's n_action_steps (default: min(8, horizon - n_obs_steps + 1)).
        #[arg(long)]
        n_action_steps: Option<usize>,
        /// Replace files in an existing folder.
        #[arg(long)]
        force: bool,
    },
}

fn refuse_existing(out: &std::path::Path, file: &str, force: bool) -> anyhow::Result<()> {
    if out.join(file).exists() && !force {
        bail!(
            "{} already holds a checkpoint (use --force to replace it)",
            out.display()
        );
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    match Args::parse().command {
        Command::Init {
            config,
            seed,
            out,
            force,
        } => {
            refuse_existing(&out, policy_model::checkpoint::CONFIG_FILE, force)?;
            let mut cfg = match config {
                Preset::Tiny => PolicyConfig::tiny(),
                Preset::MimicOne => PolicyConfig::mimic_one(),
            };
            cfg.name = format!("{}-untrained", cfg.name);
            write_random(&out, &cfg, seed).with_context(|| format!("writing {}", out.display()))?;
            println!(
                "wrote {} ({}, {} parameters, seed {seed})",
                out.display(),
                cfg.name,
                policy_model::checkpoint::parameter_count(&cfg)
            );
        }
        Command::Check { dir, rounds, dtype } => {
            let dtype = match dtype {
                Precision::F32 => DType::F32,
                Precision::F16 => DType::F16,
                Precision::Bf16 => DType::BF16,
            };
            let ckpt = Checkpoint::open(&dir)?;
            if let Some((file, tensor)) = ckpt.find_non_finite()? {
                bail!(
                    "{}: tensor `{tensor}` holds NaN or infinity",
                    file.display()
                );
            }
            drop(ckpt);
            let start = Instant::now();
            let policy = DiffusionPolicy::load(&dir, &Device::Cpu, dtype)?;
            let load = start.elapsed();
            let warm = policy.warm_up(rounds)?;
            let cfg = policy.config();
            println!("model id    {}", policy.model_id());
            println!("parameters  {}", policy.parameter_count());
            println!(
                "shape       {} cameras x Ho {} -> Ha {} x {}, global cond {}, dtype {dtype:?}",
                cfg.cameras.len(),
                cfg.obs_horizon,
                cfg.action_horizon,
                cfg.action_dim,
                cfg.global_cond_dim()
            );
            println!(
                "played      rows {}.. of the chunk ({} rows)",
                cfg.first_action_row,
                cfg.playable_rows()
            );
            println!("load        {:.1} ms", load.as_secs_f64() * 1e3);
            for (i, t) in warm.timings.iter().enumerate() {
                println!(
                    "warm-up {i}   encode {:.1} ms ({} images), denoise {:.1} ms ({} steps), total {:.1} ms",
                    t.encode.as_secs_f64() * 1e3,
                    cfg.obs_horizon * cfg.cameras.len(),
                    t.denoise.as_secs_f64() * 1e3,
                    cfg.diffusion.num_inference_steps,
                    t.total().as_secs_f64() * 1e3
                );
            }
        }
        Command::ImportLerobot {
            dir,
            out,
            vision,
            vision_config,
            name,
            force,
        } => {
            refuse_existing(&out, policy_model::checkpoint::CONFIG_FILE, force)?;
            let opts = ImportOptions {
                vision,
                vision_config,
                name,
            };
            let cfg = lerobot::import_lerobot(&dir, &out, &opts)
                .with_context(|| format!("importing {}", dir.display()))?;
            println!(
                "wrote {} ({}, {} parameters; cameras {:?}, Ho {}, Ha {}, plays rows {}..)",
                out.display(),
                cfg.name,
                policy_model::checkpoint::parameter_count(&cfg),
                cfg.cameras,
                cfg.obs_horizon,
                cfg.action_horizon,
                cfg.first_action_row
            );
        }
        Command::ExportLerobot {
            ckpt,
            out,
            n_action_steps,
            force,
        } => {
            refuse_existing(&out, lerobot::CONFIG_FILE, force)?;
            lerobot::export_lerobot(&ckpt, &out, &ExportOptions { n_action_steps })
                .with_context(|| format!("exporting {}", ckpt.display()))?;
            println!("wrote {} (lerobot DiffusionPolicy)", out.display());
        }
    }
    Ok(())
}
