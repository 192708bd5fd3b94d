//! Makes and checks policy checkpoint folders.
//!
//! ```text
//! policy-checkpoint init --config tiny --seed 1 --out /tmp/ckpt   # random, untrained
//! policy-checkpoint check configs/policies/tiny-untrained          # load, validate, warm up
//! ```

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use candle_core::{DType, Device};
use clap::{Parser, Subcommand, ValueEnum};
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
}

fn main() -> anyhow::Result<()> {
    match Args::parse().command {
        Command::Init {
            config,
            seed,
            out,
            force,
        } => {
            if out.join(policy_model::checkpoint::CONFIG_FILE).exists() && !force {
                bail!(
                    "{} already holds a checkpoint (use --force to replace it)",
                    out.display()
                );
            }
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
    }
    Ok(())
}
