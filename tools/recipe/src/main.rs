//! `recipe`: the mimic-one recipe on the simulated station.
//!
//! `recipe expert --episodes 50 --out runs/expert` runs the scripted expert operator through the
//! live station, one station per episode (its seed: robot start pose, object poses, task
//! config), and prints its success rate as the sim measures it; `--record` keeps the episodes
//! (three cameras, labelled by the sim's outcome) for training; `--dry-run` plays the expert
//! straight into the sim in this process instead (seconds an episode, no station).

use anyhow::Context;
use clap::{Parser, Subcommand};
use recipe::episode::{self, EpisodeSpec};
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
                        script,
                        script_s: end,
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
    }
}
