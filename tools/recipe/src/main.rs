//! `recipe`: the mimic-one recipe on the simulated station.
//!
//! `recipe expert --episodes 50 --out runs/expert` runs the scripted expert operator through the
//! live station, one station per episode (its seed: robot start pose, object poses, task
//! config), and prints its success rate as the sim measures it; `--record` keeps the episodes
//! (three cameras, labelled by the sim's outcome) for training; `--dry-run` plays the expert
//! straight into the sim in this process instead (seconds an episode, no station).

use anyhow::Context;
use clap::{Parser, Subcommand};
use recipe::episode::{self, Driver, EpisodeSpec};
use recipe::expert::{self, BreadScene};
use recipe::stats::Tally;
use sim_scene::rng::Rng;
use std::io::Write;
use std::path::PathBuf;
use teleop::script::ScriptedSource;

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
    },
}

/// The operator stream's rate (a tracker's is 60-90 Hz; 30 Hz is smooth at the executor's 15).
const SCRIPT_RATE_HZ: f64 = 30.0;
/// The teleop's episode button as a `buttons` bit.
const EPISODE_BUTTON_BIT: u32 = 1 << 1;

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
        } => {
            anyhow::ensure!(
                task == "bread",
                "--task {task}: the expert knows bread only (so far)"
            );
            std::fs::create_dir_all(out.join("scripts"))
                .with_context(|| format!("cannot create {}", out.display()))?;
            let results_path = out.join("results.jsonl");
            let mut results = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&results_path)?;
            let mut tally = Tally::default();
            for s in seed..seed + episodes {
                let scene = BreadScene::of_seed(s)?;
                let plan = expert::bread(&scene, &mut Rng::stream(s, 0xE4E7));
                let (outcome, wall_s, recorded) = if dry_run {
                    let t0 = std::time::Instant::now();
                    let o = recipe::rig::dry_run(sim::Scene::Bread, s, &plan)?;
                    (o, t0.elapsed().as_secs_f64(), None)
                } else {
                    let mut frames = plan.script(SCRIPT_RATE_HZ, &mut Rng::stream(s, 0x7E3));
                    let end = plan.duration_s();
                    for f in &mut frames {
                        if f.t_s < episode::BUTTON_HOLD_S || f.t_s > end - episode::BUTTON_HOLD_S {
                            f.buttons = EPISODE_BUTTON_BIT;
                        }
                    }
                    let script = out.join(format!("scripts/seed-{s:06}.jsonl"));
                    ScriptedSource::write(&script, &frames)?;
                    let spec = EpisodeSpec {
                        seed: s,
                        driver: Driver::Script {
                            script,
                            script_s: end,
                        },
                        record_into: record.then(|| out.join("episodes")),
                        task: task.clone(),
                        operator: "scripted-expert".into(),
                    };
                    let r = episode::run(&spec, &out.join(format!("stations/seed-{s:06}")))?;
                    (r.outcome, r.wall_s, r.recorded)
                };
                let success = outcome.verdict == station_msgs::TaskVerdict::Succeeded as u32;
                let failure = station_msgs::TaskFailure::from_code(outcome.failure)
                    .map_or("unknown", |f| f.label());
                tally.add(success, (!success).then_some(failure));
                let line = serde_json::json!({
                    "seed": s, "success": success, "failure": (!success).then_some(failure),
                    "max_lift_m": outcome.max_lift_m, "impact_speed_m_s": outcome.impact_speed_m_s,
                    "object_pos_m": outcome.object_pos_m, "wall_s": wall_s, "episode": recorded,
                    "dry_run": dry_run,
                });
                writeln!(results, "{line}")?;
                println!(
                    "seed {s}: {} (lift {:.3} m, impact {:.2} m/s, loaf at [{:.3} {:.3} {:.3}]) in {wall_s:.1} s",
                    if success { "success" } else { failure },
                    outcome.max_lift_m,
                    outcome.impact_speed_m_s,
                    outcome.object_pos_m[0],
                    outcome.object_pos_m[1],
                    outcome.object_pos_m[2],
                );
            }
            println!("expert, {task}: {}", tally.summary());
            println!("per episode: {}", results_path.display());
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
        } => {
            anyhow::ensure!(
                task == "bread",
                "--task {task}: only bread is judged by the sim (so far)"
            );
            let absolute = |p: &PathBuf, what: &str| {
                std::path::absolute(p)
                    .ok()
                    .filter(|a| a.join("config.json").is_file())
                    .with_context(|| {
                        format!("{what} {}: no checkpoint there (config.json)", p.display())
                    })
            };
            let checkpoint = absolute(&checkpoint, "--checkpoint")?;
            let start_checkpoint = absolute(&start_checkpoint, "--start-checkpoint")?;
            std::fs::create_dir_all(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            let mut results = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(out.join("results.jsonl"))?;
            let mut resets = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(out.join("reset_scenes.jsonl"))?;
            let mut tally = Tally::default();
            for s in seed..seed + episodes {
                let spec = EpisodeSpec {
                    seed: s,
                    driver: Driver::Policy {
                        start_checkpoint: start_checkpoint.clone(),
                        checkpoint: checkpoint.clone(),
                        seconds,
                    },
                    record_into: record.then(|| out.join("episodes")),
                    task: task.clone(),
                    operator: "policy".into(),
                };
                let r = episode::run(&spec, &out.join(format!("stations/seed-{s:06}")))?;
                let failure = r.failure();
                tally.add(r.success(), failure);
                let o = &r.outcome;
                let line = serde_json::json!({
                    "seed": s, "success": r.success(), "failure": failure,
                    "max_lift_m": o.max_lift_m, "impact_speed_m_s": o.impact_speed_m_s,
                    "object_pos_m": o.object_pos_m, "sim_s": r.sim_s, "wall_s": r.wall_s,
                    "episode": r.recorded, "checkpoint": checkpoint,
                });
                writeln!(results, "{line}")?;
                if let Some(f) = failure {
                    // A reset scene for the next round of collection: the scene (its seed) and
                    // how the policy failed in it.
                    let scene = serde_json::json!({
                        "scene": "bread", "seed": s, "failure": f, "object_pos_m": o.object_pos_m,
                        "checkpoint": checkpoint,
                    });
                    writeln!(resets, "{scene}")?;
                }
                println!(
                    "seed {s}: {} after {:.1} s sim ({:.1} s wall)",
                    failure.unwrap_or("success"),
                    r.sim_s,
                    r.wall_s
                );
            }
            println!(
                "policy {}, {task}: {}",
                checkpoint.display(),
                tally.summary()
            );
            Ok(())
        }
    }
}
