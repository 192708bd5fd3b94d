//! `recipe`: the mimic-one recipe on the simulated station.
//!
//! - `recipe expert --episodes 50 --out runs/expert` runs the scripted expert operator through
//!   the live station, one station per episode (its seed: robot start pose, object poses, task
//!   config), and prints its success rate as the sim measures it; `--record` keeps the episodes
//!   (three cameras, labelled by the sim's outcome); `--dry-run` plays the expert straight into
//!   the sim in this process instead (seconds an episode, no station).
//! - `recipe eval --checkpoint DIR --episodes 30 --out runs/eval` evaluates a checkpoint, each
//!   episode on an unseen seed with the checkpoint hot-swapped into a live station.
//! - `recipe run --demos 100 --out runs/bread` does it all: collect, curate, train, evaluate,
//!   and prints the paper's table; run again, it goes on where it stopped.

use anyhow::Context;
use clap::{Parser, Subcommand};
use recipe::runs::{self, EvalRun, ExpertRun};
use station_msgs::StagedFailure;
use std::path::{Path, PathBuf};
use std::process::Command;

#[derive(Parser)]
#[command(about = "The mimic-one recipe on the simulated station")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// The scripted expert operator's episodes, through the live station.
    Expert {
        #[arg(long, default_value = "bread")]
        task: String,
        #[arg(long, default_value_t = 50)]
        episodes: u64,
        /// The first episode's seed; the others follow it.
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Where scripts, stations, logs and recordings go.
        #[arg(long)]
        out: PathBuf,
        /// Record the episodes (three sim cameras) into OUT/episodes, labelled by the sim.
        #[arg(long)]
        record: bool,
        /// Play the expert straight into the sim in this process (no station).
        #[arg(long)]
        dry_run: bool,
        /// A new task config (table, floor, light) every this many episodes (the paper: about
        /// 100); without it every episode's seed draws its own.
        #[arg(long)]
        config_every: Option<u64>,
        /// Self-correction episodes: the sim stages this failure at each start (bread: no_grasp,
        /// unstable_grasp) and the expert recovers; recorded as self_correction.
        #[arg(long, value_parser = parse_stage, default_value = "none")]
        stage: StagedFailure,
    },
    /// A checkpoint's success rate: each episode a fresh station on a seed (its task config)
    /// the checkpoint has not been trained on, the checkpoint hot-swapped in through the
    /// orchestrator, then the policy driving; failures are written as reset scenes.
    Eval {
        #[arg(long)]
        checkpoint: PathBuf,
        #[arg(long, default_value = "bread")]
        task: String,
        #[arg(long, default_value_t = 30)]
        episodes: u64,
        /// The first episode's seed (keep evaluation seeds apart from the training data's).
        #[arg(long, default_value_t = 900_000)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// The policy the station starts with, before the swap.
        #[arg(long, default_value = "configs/policies/tiny-untrained")]
        start_checkpoint: PathBuf,
        /// Sim seconds the policy gets (the expert takes about 20).
        #[arg(long, default_value_t = 45.0)]
        seconds: f64,
        /// Record the rollouts into OUT/episodes.
        #[arg(long)]
        record: bool,
        /// A new task config every this many episodes (config ids from --seed: keep them apart
        /// from the training data's).
        #[arg(long)]
        config_every: Option<u64>,
    },
    /// The whole recipe: the expert's demonstrations (recorded, labelled by the sim), curated,
    /// exported and trained on, the trained policy evaluated through the live station; prints the
    /// paper's table. Every stage resumes: run the same command again after a stop.
    Run {
        #[arg(long, default_value = "bread")]
        task: String,
        #[arg(long, default_value_t = 100)]
        demos: u64,
        /// The first demonstration's seed.
        #[arg(long, default_value_t = 10_000)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// A new task config every this many demonstrations (and evaluation episodes).
        #[arg(long)]
        config_every: Option<u64>,
        #[command(flatten)]
        budget: Budget,
    },
    /// The paper's central claim: the same curated demonstrations (those of a `recipe run`
    /// folder) and the same training budget, with the arm's poses relative to the last observed
    /// pose, absolute, and relative to the chunk's first commanded pose (the known bug); each
    /// evaluated through the live station; prints their success rates side by side. Resumes.
    Ablation {
        #[arg(long, default_value = "bread")]
        task: String,
        /// A `recipe run` folder: its curated demonstrations (FROM/collect/episodes).
        #[arg(long)]
        from: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        budget: Budget,
    },
}

/// What a run trains and evaluates with (`run` and `ablation` alike).
#[derive(clap::Args)]
struct Budget {
    /// The policy trained: the tiny config's networks at this image size (224: the station's
    /// cameras; smaller trains several times faster on a CPU).
    #[arg(long, default_value_t = 96)]
    image_size: u32,
    #[arg(long, default_value_t = 3000)]
    steps: u64,
    #[arg(long, default_value_t = 32)]
    batch_size: u64,
    /// Stop training after this many steps in this invocation (run again to go on).
    #[arg(long)]
    train_stop_after: Option<u64>,
    #[arg(long, default_value_t = 30)]
    eval_episodes: u64,
    /// The first evaluation seed (apart from the demonstrations').
    #[arg(long, default_value_t = 900_000)]
    eval_seed: u64,
    /// Sim seconds the policy gets in an evaluation episode.
    #[arg(long, default_value_t = 45.0)]
    seconds: f64,
    /// The policy the evaluation stations start with, before the swap.
    #[arg(long, default_value = "configs/policies/tiny-untrained")]
    start_checkpoint: PathBuf,
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("recipe: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    match Cli::parse().command {
        Cmd::Expert {
            task,
            episodes,
            seed,
            out,
            record,
            dry_run,
            config_every,
            stage,
        } => {
            let tally = runs::expert(&ExpertRun {
                task: task.clone(),
                seeds: runs::seeds(seed, episodes, config_every)?,
                out: out.clone(),
                record,
                dry_run,
                stage,
            })?;
            println!("expert, {task}: {}", tally.summary());
            println!("per episode: {}", out.join("results.jsonl").display());
            Ok(())
        }
        Cmd::Eval {
            checkpoint,
            task,
            episodes,
            seed,
            out,
            start_checkpoint,
            seconds,
            record,
            config_every,
        } => {
            let tally = runs::eval(&EvalRun {
                task: task.clone(),
                checkpoint: checkpoint.clone(),
                start_checkpoint,
                seeds: runs::seeds(seed, episodes, config_every)?,
                out,
                seconds,
                record,
            })?;
            println!(
                "policy {}, {task}: {}",
                checkpoint.display(),
                tally.summary()
            );
            Ok(())
        }
        Cmd::Run {
            task,
            demos,
            seed,
            out,
            config_every,
            budget:
                Budget {
                    image_size,
                    steps,
                    batch_size,
                    train_stop_after,
                    eval_episodes,
                    eval_seed,
                    seconds,
                    start_checkpoint,
                },
        } => {
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            let start_checkpoint = runs::checkpoint_dir(&start_checkpoint, "--start-checkpoint")?;
            // 1. Demonstrations.
            let collect = out.join("collect");
            let collected = recipe::timing::timed(&out, "collect", || {
                runs::expert(&ExpertRun {
                    task: task.clone(),
                    seeds: runs::seeds(seed, demos, config_every)?,
                    out: collect.clone(),
                    record: true,
                    dry_run: false,
                    stage: StagedFailure::None,
                })
            })?;
            println!("collected: {}", collected.summary());
            // 2. Curation.
            let episodes = collect.join("episodes");
            let (kept, removed) = runs::curate(&episodes)?;
            println!(
                "curated: {kept} kept, {removed} removed by {}",
                runs::CURATOR
            );
            // 3. Training.
            let policy = out.join("policy.json");
            write_policy_config(&start_checkpoint, image_size, &task, &policy)?;
            let train_out = out.join("train");
            let finished = recipe::timing::timed(&out, "train", || {
                train(
                    &episodes,
                    &task,
                    &policy,
                    &train_out,
                    steps,
                    batch_size,
                    train_stop_after,
                    &[],
                )
            })?;
            let Some(checkpoint) = finished else {
                println!(
                    "training stopped before step {steps}: run the same command again to go on"
                );
                return Ok(());
            };
            // 4. Evaluation.
            let evaluated = recipe::timing::timed(&out, "eval", || {
                runs::eval(&EvalRun {
                    task: task.clone(),
                    checkpoint: checkpoint.clone(),
                    start_checkpoint: start_checkpoint.clone(),
                    seeds: runs::seeds(eval_seed, eval_episodes, config_every)?,
                    out: out.join("eval"),
                    seconds,
                    record: false,
                })
            })?;
            print_table(
                &task, &collected, kept, removed, image_size, steps, &evaluated, &out,
            )?;
            Ok(())
        }
        Cmd::Ablation {
            task,
            from,
            out,
            budget:
                Budget {
                    image_size,
                    steps,
                    batch_size,
                    train_stop_after,
                    eval_episodes,
                    eval_seed,
                    seconds,
                    start_checkpoint,
                },
        } => {
            let episodes = from.join("collect/episodes");
            anyhow::ensure!(
                episodes.is_dir(),
                "--from {}: no collect/episodes there (a `recipe run` folder)",
                from.display()
            );
            let start_checkpoint = runs::checkpoint_dir(&start_checkpoint, "--start-checkpoint")?;
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            let policy = out.join("policy.json");
            write_policy_config(&start_checkpoint, image_size, &task, &policy)?;
            // Every representation's training first (the long part), then every evaluation.
            let mut trained = Vec::new();
            for base in action_repr::ActionBase::ALL {
                let dir = out.join(base.name());
                let name = format!("ablation-{}", base.name());
                let finished = train(
                    &episodes,
                    &task,
                    &policy,
                    &dir.join("train"),
                    steps,
                    batch_size,
                    train_stop_after,
                    &["--action-base", base.name(), "--name", &name],
                )?;
                trained.push((base, dir, finished));
            }
            if trained.iter().any(|(_, _, f)| f.is_none()) {
                println!(
                    "training stopped before step {steps}: run the same command again to go on"
                );
                return Ok(());
            }
            let mut rows = Vec::new();
            for (base, dir, checkpoint) in trained {
                let tally = runs::eval(&EvalRun {
                    task: task.clone(),
                    checkpoint: checkpoint.expect("checked above"),
                    start_checkpoint: start_checkpoint.clone(),
                    seeds: runs::seeds(eval_seed, eval_episodes, None)?,
                    out: dir.join("eval"),
                    seconds,
                    record: false,
                })?;
                rows.push((base, tally));
            }
            println!();
            println!("| Arm poses relative to | Success (95 % CI) | Failures |");
            println!("|---|---|---|");
            for (base, t) in rows {
                let (lo, hi) = recipe::stats::wilson_95(t.successes, t.episodes);
                let failures: Vec<String> =
                    t.failures.iter().map(|(m, n)| format!("{m} {n}")).collect();
                println!(
                    "| {} | {}/{} = {:.1} % ({:.1}-{:.1} %) | {} |",
                    base.name(),
                    t.successes,
                    t.episodes,
                    100.0 * t.rate(),
                    100.0 * lo,
                    100.0 * hi,
                    if failures.is_empty() {
                        "-".into()
                    } else {
                        failures.join(", ")
                    }
                );
            }
            println!(
                "(the same demonstrations, {steps} steps of batch {batch_size} each, tiny at {image_size} px)"
            );
            Ok(())
        }
    }
}

/// The tiny config's networks at `image_size` (the start checkpoint's config, resized).
fn write_policy_config(
    start: &Path,
    image_size: u32,
    task: &str,
    out: &Path,
) -> anyhow::Result<()> {
    let path = start.join("config.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut c: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    c["name"] = format!("recipe-{task}-{image_size}px").into();
    c["vision"]["image_size"] = image_size.into();
    c["image"]["out_size"] = image_size.into();
    std::fs::write(out, serde_json::to_string_pretty(&c)?)?;
    Ok(())
}

/// The newest finished checkpoint of a training run (`checkpoints/<step>`), and its step.
fn latest_checkpoint(train_out: &Path) -> Option<(u64, PathBuf)> {
    std::fs::read_dir(train_out.join("checkpoints"))
        .ok()?
        .flatten()
        .filter_map(|e| {
            let step: u64 = e.file_name().to_str()?.parse().ok()?;
            Some((step, e.path()))
        })
        .max_by_key(|(step, _)| *step)
}

/// Steps between a run's checkpoints (and validations).
const SAVE_EVERY: u64 = 250;

/// Trains (or resumes training) with the `train` tool beside this one; the final checkpoint
/// once the run reached `steps`.
fn train(
    episodes: &Path,
    task: &str,
    policy: &Path,
    train_out: &Path,
    steps: u64,
    batch_size: u64,
    stop_after: Option<u64>,
    extra: &[&str],
) -> anyhow::Result<Option<PathBuf>> {
    if let Some((step, dir)) = latest_checkpoint(train_out)
        && step >= steps
    {
        return Ok(Some(dir));
    }
    let tool = std::env::current_exe()?
        .parent()
        .context("the tool's folder")?
        .join("train");
    let mut cmd = Command::new(&tool);
    // The data always (a resumed run reuses its export of it), then either where to go on or
    // the run's settings.
    cmd.arg("--episodes")
        .arg(episodes)
        .args(["--task", task])
        .arg("--out")
        .arg(train_out);
    match latest_checkpoint(train_out) {
        Some((step, dir)) => {
            println!("training: resuming at step {step}");
            cmd.arg("--resume").arg(dir);
        }
        None => {
            cmd.arg("--policy")
                .arg(policy)
                .args(["--steps", &steps.to_string()])
                .args(["--batch-size", &batch_size.to_string()])
                // A stop loses at most this much training.
                .args(["--save-every", &SAVE_EVERY.to_string()])
                .args(["--val-every", &SAVE_EVERY.to_string()])
                .args(extra);
        }
    }
    if let Some(n) = stop_after {
        cmd.args(["--stop-after", &n.to_string()]);
    }
    let status = cmd
        .status()
        .with_context(|| format!("cannot run {}", tool.display()))?;
    anyhow::ensure!(status.success(), "{} failed ({status})", tool.display());
    Ok(latest_checkpoint(train_out)
        .filter(|(step, _)| *step >= steps)
        .map(|(_, dir)| dir))
}

#[allow(clippy::too_many_arguments)]
fn print_table(
    task: &str,
    collected: &recipe::stats::Tally,
    kept: usize,
    removed: usize,
    image_size: u32,
    steps: u64,
    evaluated: &recipe::stats::Tally,
    out: &Path,
) -> anyhow::Result<()> {
    // Every invocation's time, a stopped one's included (`recipe::timing`).
    let stage_s = recipe::timing::stage_seconds(out)?;
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let minutes = |s: &str| stage_s.get(s).copied().unwrap_or(0.0) / 60.0;
    println!();
    println!(
        "| Task | Demos (success / filtered) | Policy | Steps | Success (95 % CI) | Failures | Collect / train / eval (min, {cores} cores) |"
    );
    println!("|---|---|---|---|---|---|---|");
    let failures: Vec<String> = evaluated
        .failures
        .iter()
        .map(|(m, n)| format!("{m} {n}"))
        .collect();
    let (lo, hi) = recipe::stats::wilson_95(evaluated.successes, evaluated.episodes);
    println!(
        "| {task} | {} ({kept} / {}) | tiny, {image_size} px | {steps} | {}/{} = {:.1} % ({:.1}-{:.1} %) | {} | {:.0} / {:.0} / {:.0} |",
        collected.episodes,
        removed + collected.episodes - collected.successes,
        evaluated.successes,
        evaluated.episodes,
        100.0 * evaluated.rate(),
        100.0 * lo,
        100.0 * hi,
        if failures.is_empty() {
            "-".into()
        } else {
            failures.join(", ")
        },
        minutes("collect"),
        minutes("train"),
        minutes("eval"),
    );
    Ok(())
}

/// A staged failure by its label.
fn parse_stage(label: &str) -> Result<StagedFailure, String> {
    StagedFailure::from_label(label).ok_or_else(|| {
        let all: Vec<&str> = StagedFailure::ALL.iter().map(|k| k.label()).collect();
        format!("{label:?}: one of {}", all.join(", "))
    })
}
