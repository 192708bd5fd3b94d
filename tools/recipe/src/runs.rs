//! The recipe's stages as a collector, an evaluator and a whole run drive them: the expert's
//! episodes, a checkpoint's evaluation, the curation of collected episodes. Each stage appends
//! one line per episode to its folder's `results.jsonl` and, run again, skips the seeds it has
//! done: a stopped run goes on where it stopped.

use crate::battery::{self, BatteryScene};
use crate::bottles::{self, BottlesScene};
use crate::episode::{self, Driver, EpisodeSpec};
use crate::expert::{self, BreadScene, Plan};
use crate::stats::Tally;
use anyhow::Context;
use episode_store::{Label, Store};
use sim_scene::rng::Rng;
use station_msgs::StagedFailure;
use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use teleop::script::ScriptedSource;

/// The operator stream's rate (a tracker's is 60-90 Hz; 30 Hz is smooth at the executor's 15).
pub const SCRIPT_RATE_HZ: f64 = 30.0;
/// The teleop's episode button as a `buttons` bit.
const EPISODE_BUTTON_BIT: u32 = 1 << 1;
/// The operator name the expert's episodes carry (a curator must be someone else).
pub const EXPERT: &str = "scripted-expert";
pub const CURATOR: &str = "recipe-curator";

/// The episode seeds of a stage: `n` episodes from `first`, each its own task config, or with
/// `config_every`, a new config (table, floor, light) every that many episodes, config ids
/// counted from `first` too (`sim_scene::task::episode_seed`).
pub fn seeds(first: u64, n: u64, config_every: Option<u64>) -> anyhow::Result<Vec<u64>> {
    let small = |v: u64, what: &str| {
        u32::try_from(v).map_err(|_| anyhow::anyhow!("{what} {v}: with --config-every, below 2^32"))
    };
    (first..first + n)
        .map(|s| match config_every {
            None => Ok(s),
            Some(0) => anyhow::bail!("--config-every 0: at least 1"),
            Some(every) => Ok(sim_scene::task::episode_seed(
                small(first + (s - first) / every, "config")?,
                small(s, "seed")?,
            )),
        })
        .collect()
}

/// The seeds a stage's `results.jsonl` has, and their tally.
fn done(results: &Path) -> anyhow::Result<(BTreeSet<u64>, Tally)> {
    let mut seeds = BTreeSet::new();
    let mut tally = Tally::default();
    let Ok(text) = std::fs::read_to_string(results) else {
        return Ok((seeds, tally));
    };
    for (i, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line)
            .with_context(|| format!("{}:{}: not JSON", results.display(), i + 1))?;
        let seed = v["seed"]
            .as_u64()
            .with_context(|| format!("{}:{}: no seed", results.display(), i + 1))?;
        if seeds.insert(seed) {
            tally.add(v["success"].as_bool() == Some(true), v["failure"].as_str());
        }
    }
    Ok((seeds, tally))
}

fn append(path: &Path) -> anyhow::Result<std::fs::File> {
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// What [`expert`] runs.
#[derive(Debug, Clone)]
pub struct ExpertRun {
    pub task: String,
    pub seeds: Vec<u64>,
    pub out: PathBuf,
    pub record: bool,
    pub dry_run: bool,
    /// Self-correction episodes: the sim stages this failure at each episode's start and the
    /// expert recovers from it (recorded as `self_correction` with the failure).
    pub stage: StagedFailure,
}

/// The sim scene of a task (`--task`): the scenes whose task the sim judges.
pub fn scene_of(task: &str) -> anyhow::Result<sim::Scene> {
    sim::Scene::ALL
        .into_iter()
        .find(|s| {
            s.name() == task
                && matches!(
                    s,
                    sim::Scene::Bread | sim::Scene::Bottles | sim::Scene::Battery
                )
        })
        .with_context(|| format!("--task {task}: the tasks are bread, bottles and battery"))
}

/// The expert's plan of the episode of seed `s` (with `stage` staged on it).
fn expert_plan(scene: sim::Scene, s: u64, stage: StagedFailure) -> anyhow::Result<Plan> {
    anyhow::ensure!(
        scene == sim::Scene::Bread || stage == StagedFailure::None,
        "--stage {}: the sim stages failures for bread only (so far)",
        stage.label()
    );
    match scene {
        sim::Scene::Bread => {
            let bread = BreadScene::of_staged(s, stage)?;
            Ok(expert::bread(&bread, &mut Rng::stream(s, 0xE4E7)))
        }
        sim::Scene::Battery => {
            let cell = BatteryScene::of_seed(s)?;
            Ok(battery::battery(&cell, &mut Rng::stream(s, 0xBA77)))
        }
        sim::Scene::Bottles => {
            let rack = BottlesScene::of_seed(s)?;
            Ok(bottles::bottles(&rack, &mut Rng::stream(s, 0xB071)))
        }
        other => anyhow::bail!("--task {}: no expert for this scene", other.name()),
    }
}

/// The scripted expert's episodes, one station each; prints a line per episode and returns the
/// tally of all episodes in `out` (earlier invocations included).
pub fn expert(run: &ExpertRun) -> anyhow::Result<Tally> {
    let scene = scene_of(&run.task)?;
    // Refused before the first station comes up.
    expert_plan(scene, run.seeds.first().copied().unwrap_or(0), run.stage)?;
    let out = &run.out;
    std::fs::create_dir_all(out.join("scripts"))
        .with_context(|| format!("cannot create {}", out.display()))?;
    let results_path = out.join("results.jsonl");
    let (done_seeds, mut tally) = done(&results_path)?;
    let mut results = append(&results_path)?;
    for s in run
        .seeds
        .iter()
        .copied()
        .filter(|s| !done_seeds.contains(s))
    {
        let plan = expert_plan(scene, s, run.stage)?;
        let t0 = std::time::Instant::now();
        let (outcome, recorded) = if run.dry_run {
            (crate::rig::dry_run(scene, s, run.stage, &plan)?, None)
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
                scene,
                driver: Driver::Script {
                    script,
                    script_s: end,
                },
                record_into: run.record.then(|| out.join("episodes")),
                task: run.task.clone(),
                operator: EXPERT.into(),
                stage: run.stage,
            };
            let r = episode::run(&spec, &out.join(format!("stations/seed-{s:06}")))?;
            (r.outcome, r.recorded)
        };
        let wall_s = t0.elapsed().as_secs_f64();
        let success = outcome.verdict == station_msgs::TaskVerdict::Succeeded as u32;
        let failure =
            station_msgs::TaskFailure::from_code(outcome.failure).map_or("unknown", |f| f.label());
        tally.add(success, (!success).then_some(failure));
        let line = serde_json::json!({
            "seed": s, "success": success, "failure": (!success).then_some(failure),
            "max_lift_m": outcome.max_lift_m, "impact_speed_m_s": outcome.impact_speed_m_s,
            "object_pos_m": outcome.object_pos_m, "wall_s": wall_s, "episode": recorded,
            "dry_run": run.dry_run, "stage": run.stage.label(),
        });
        writeln!(results, "{line}")?;
        println!(
            "seed {s}: {} (lift {:.3} m, impact {:.2} m/s, {} at [{:.3} {:.3} {:.3}]) in {wall_s:.1} s",
            if success { "success" } else { failure },
            outcome.max_lift_m,
            outcome.impact_speed_m_s,
            scene.name(),
            outcome.object_pos_m[0],
            outcome.object_pos_m[1],
            outcome.object_pos_m[2],
        );
    }
    Ok(tally)
}

/// What [`eval`] runs.
#[derive(Debug, Clone)]
pub struct EvalRun {
    pub task: String,
    pub checkpoint: PathBuf,
    pub start_checkpoint: PathBuf,
    pub seeds: Vec<u64>,
    pub out: PathBuf,
    pub seconds: f64,
    pub record: bool,
}

/// A checkpoint folder, made absolute; the error names the option and the path.
pub fn checkpoint_dir(p: &Path, what: &str) -> anyhow::Result<PathBuf> {
    std::path::absolute(p)
        .ok()
        .filter(|a| a.join("config.json").is_file())
        .with_context(|| format!("{what} {}: no checkpoint there (config.json)", p.display()))
}

/// A checkpoint's episodes, one fresh station each with the checkpoint hot-swapped in; the
/// failures are appended to `out/reset_scenes.jsonl`. Returns the tally of all episodes in `out`.
pub fn eval(run: &EvalRun) -> anyhow::Result<Tally> {
    let scene = scene_of(&run.task)?;
    let checkpoint = checkpoint_dir(&run.checkpoint, "--checkpoint")?;
    let start_checkpoint = checkpoint_dir(&run.start_checkpoint, "--start-checkpoint")?;
    let out = &run.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let results_path = out.join("results.jsonl");
    let (done_seeds, mut tally) = done(&results_path)?;
    let mut results = append(&results_path)?;
    let mut resets = append(&out.join("reset_scenes.jsonl"))?;
    for s in run
        .seeds
        .iter()
        .copied()
        .filter(|s| !done_seeds.contains(s))
    {
        let spec = EpisodeSpec {
            seed: s,
            scene,
            driver: Driver::Policy {
                start_checkpoint: start_checkpoint.clone(),
                checkpoint: checkpoint.clone(),
                seconds: run.seconds,
            },
            record_into: run.record.then(|| out.join("episodes")),
            task: run.task.clone(),
            operator: "policy".into(),
            stage: StagedFailure::None,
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
            // A reset scene for the next round of collection: the scene (its seed) and how the
            // policy failed in it.
            let scene = serde_json::json!({
                "scene": scene.name(), "seed": s, "failure": f, "object_pos_m": o.object_pos_m,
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
    Ok(tally)
}

/// Impacts above this share of the gentle bound make a success "ambiguous" for the curator: it
/// landed nearly hard enough to fail.
const AMBIGUOUS_IMPACT_SHARE: f64 = 0.9;

/// The curator (paper, protocol step 3: not the collector): of the labelled successes in
/// `dir`, keeps the clean ones and removes a recording that lost samples or a success that
/// nearly failed (an impact near the gentle bound). Episodes curated already are left as they
/// are. Returns (kept, removed) over the folder.
pub fn curate(dir: &Path) -> anyhow::Result<(usize, usize)> {
    let store = Store::open(dir).with_context(|| format!("episodes {}", dir.display()))?;
    let (mut kept, mut removed) = (0, 0);
    for index in store.indexes()? {
        let mut meta = store.load(index)?;
        if meta.label != Label::Success {
            continue;
        }
        if let Some(c) = &meta.curation {
            if c.kept {
                kept += 1
            } else {
                removed += 1
            }
            continue;
        }
        let gentle = sim_scene::outcome::GENTLE_IMPACT_M_S;
        let reason = if meta.total_lost() > 0 {
            Some(format!("the recording lost {} samples", meta.total_lost()))
        } else if let Some(o) = &meta.sim_outcome
            && o.impact_speed_m_s > AMBIGUOUS_IMPACT_SHARE * gentle
        {
            Some(format!(
                "ambiguous completion: met the basket at {:.2} m/s (gentle: at most {gentle})",
                o.impact_speed_m_s
            ))
        } else {
            None
        };
        let keep = reason.is_none();
        dataset::curate(&mut meta, keep, CURATOR, reason.as_deref().unwrap_or(""))
            .map_err(anyhow::Error::msg)?;
        store.save(&meta)?;
        if keep { kept += 1 } else { removed += 1 }
    }
    Ok((kept, removed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_scene::task::config_of;

    #[test]
    fn seeds_change_their_config_every_n_episodes() {
        assert_eq!(seeds(10, 3, None).unwrap(), vec![10, 11, 12]);
        let s = seeds(10, 5, Some(2)).unwrap();
        let configs: Vec<Option<u64>> = s.iter().map(|&s| config_of(s)).collect();
        assert_eq!(configs, [10, 10, 11, 11, 12].map(Some));
        // Every episode is its own (start pose, objects, distractors).
        let unique: BTreeSet<u64> = s.iter().copied().collect();
        assert_eq!(unique.len(), 5);
        assert!(seeds(10, 1, Some(0)).is_err());
    }
}
