//! The recorded episodes as a dataset (docs/architecture.md section 10; the recipe in section 7):
//! what was collected per task, what a curator kept, when to change the task config, which
//! scenes to reset to after evaluation failures, and a train / validation split.
//!
//! Everything here reads and writes episode metadata only (`episode-store`); the MCAP files are
//! never touched. [`export`] reads them (through `episode-mcap`) into a LeRobot v3.0 dataset;
//! [`import`] makes episodes of one.

pub mod export;
pub mod import;

use episode_store::{Curation, EpisodeMeta, FileStatus, Label};
use rand_core::{RngCore, SeedableRng};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// Episodes recorded on one task config before the protocol changes it (the paper: about 100).
pub const EPISODES_PER_CONFIG: usize = 100;

/// The task config an episode was collected on: what the operator noted (table, background,
/// lighting), else the sim's drawn config (its distractors aside), else its scene and seed.
pub fn task_config(m: &EpisodeMeta) -> String {
    if !m.task_note.is_empty() {
        return m.task_note.clone();
    }
    if let Some(c) = &m.task_config {
        return c.config();
    }
    match (&m.scene, m.sim_seed) {
        (Some(scene), Some(seed)) => format!("{scene} seed {seed}"),
        (Some(scene), None) => scene.clone(),
        _ => "(none noted)".into(),
    }
}

/// Why an episode is not training data, if it is not.
pub fn filtered_because(m: &EpisodeMeta) -> Option<String> {
    if m.discarded {
        return Some("discarded by the operator".into());
    }
    if let Some(c) = &m.curation
        && !c.kept
    {
        return Some(format!("removed by {}: {}", c.curator, c.reason));
    }
    match m.status {
        FileStatus::Complete => None,
        FileStatus::Interrupted => Some("interrupted recording".into()),
        FileStatus::Recording => Some("still recording".into()),
    }
}

/// Training data: complete, not discarded, not removed by a curator, labelled a success.
pub fn is_training_data(m: &EpisodeMeta) -> bool {
    filtered_because(m).is_none() && m.label == Label::Success
}

fn label_name(l: Label) -> &'static str {
    match l {
        Label::Unlabelled => "unlabelled",
        Label::Success => "success",
        Label::Failure => "failure",
    }
}

fn duration_s(m: &EpisodeMeta) -> Option<f64> {
    m.ended_unix_ns
        .map(|e| e.saturating_sub(m.started_unix_ns) as f64 / 1e9)
}

/// One line per episode.
pub fn list(episodes: &[EpisodeMeta]) -> String {
    let mut s = format!(
        "{:>6}  {:<12} {:<16} {:<10} {:<11} {:<11} {:<24} {:>8} {:>9} {:>6} {:>9}\n",
        "EP",
        "TASK",
        "KIND",
        "OPERATOR",
        "LABEL",
        "STATUS",
        "CURATION",
        "SECONDS",
        "MESSAGES",
        "LOST",
        "MB"
    );
    for m in episodes {
        let curation = match (&m.curation, m.discarded) {
            (_, true) => "discarded".to_string(),
            (Some(c), _) if c.kept => format!("kept ({})", c.curator),
            (Some(c), _) => format!("removed ({})", c.curator),
            (None, _) => "-".into(),
        };
        let status = match m.status {
            FileStatus::Recording => "recording",
            FileStatus::Complete => "complete",
            FileStatus::Interrupted => "interrupted",
        };
        let _ = writeln!(
            s,
            "{:>6}  {:<12} {:<16} {:<10} {:<11} {:<11} {:<24} {:>8} {:>9} {:>6} {:>9.1}",
            m.index,
            m.task,
            m.kind,
            m.operator,
            label_name(m.label),
            status,
            curation,
            duration_s(m).map_or("-".into(), |d| format!("{d:.1}")),
            m.messages.values().sum::<u64>(),
            m.total_lost(),
            m.bytes as f64 / 1e6
        );
    }
    s
}

/// The paper's table per task: episodes, successes, filtered, task configs.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct TaskStats {
    pub episodes: usize,
    pub success: usize,
    /// Successes left out of training data (discarded, removed by a curator, interrupted).
    pub filtered: usize,
    /// Successes that are training data.
    pub kept: usize,
    pub task_configs: usize,
    pub demonstrations: usize,
    pub self_corrections: usize,
    pub rollouts: usize,
    pub rollout_successes: usize,
}

pub fn stats(episodes: &[EpisodeMeta]) -> BTreeMap<String, TaskStats> {
    let mut out: BTreeMap<String, TaskStats> = BTreeMap::new();
    let mut configs: BTreeMap<String, std::collections::BTreeSet<String>> = BTreeMap::new();
    for m in episodes {
        let t = out.entry(m.task.clone()).or_default();
        t.episodes += 1;
        match m.kind.as_str() {
            "demonstration" => t.demonstrations += 1,
            "self_correction" => t.self_corrections += 1,
            "policy_rollout" => {
                t.rollouts += 1;
                t.rollout_successes += usize::from(m.label == Label::Success);
            }
            _ => {}
        }
        if m.label == Label::Success {
            t.success += 1;
            if filtered_because(m).is_some() {
                t.filtered += 1;
            } else {
                t.kept += 1;
            }
        }
        configs
            .entry(m.task.clone())
            .or_default()
            .insert(task_config(m));
    }
    for (task, set) in configs {
        if let Some(t) = out.get_mut(&task) {
            t.task_configs = set.len();
        }
    }
    out
}

pub fn stats_table(stats: &BTreeMap<String, TaskStats>) -> String {
    let mut s = String::from(
        "| task | episodes | # success | # filtered | # kept | # task configs | demos / self-corrections / rollouts | rollout success |\n|---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for (task, t) in stats {
        let rate = if t.rollouts > 0 {
            format!(
                "{:.1} % ({} of {})",
                100.0 * t.rollout_successes as f64 / t.rollouts as f64,
                t.rollout_successes,
                t.rollouts
            )
        } else {
            "-".into()
        };
        let _ = writeln!(
            s,
            "| {task} | {} | {} | {} | {} | {} | {} / {} / {} | {rate} |",
            t.episodes,
            t.success,
            t.filtered,
            t.kept,
            t.task_configs,
            t.demonstrations,
            t.self_corrections,
            t.rollouts
        );
    }
    s
}

/// Where collection on `task` stands against [`EPISODES_PER_CONFIG`]: the config of its newest
/// episode, how many episodes it has, and what to do.
pub fn advise(episodes: &[EpisodeMeta], task: &str, per_config: usize) -> String {
    let of_task: Vec<&EpisodeMeta> = episodes
        .iter()
        .filter(|m| m.task == task && m.kind != "policy_rollout")
        .collect();
    let Some(newest) = of_task.last() else {
        return format!("task {task}: no episodes yet; start on any task config");
    };
    let config = task_config(newest);
    let on_config = of_task
        .iter()
        .filter(|m| task_config(m) == config && m.status != FileStatus::Recording)
        .count();
    if on_config >= per_config {
        format!(
            "task {task}: {on_config} episodes on config \"{config}\" (the protocol's {per_config}): \
             change the task config (table, background, lighting) now"
        )
    } else {
        format!(
            "task {task}: {on_config} episodes on config \"{config}\"; change the task config after \
             {} more",
            per_config - on_config
        )
    }
}

/// Evaluation failures: the rollouts labelled failure, whose scenes are reset to collect
/// self-correction data from.
pub fn resets(episodes: &[EpisodeMeta]) -> Vec<&EpisodeMeta> {
    episodes
        .iter()
        .filter(|m| m.kind == "policy_rollout" && m.label == Label::Failure && !m.discarded)
        .collect()
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Split {
    pub seed: u64,
    pub validation_fraction: f64,
    pub train: Vec<u32>,
    pub validation: Vec<u32>,
}

/// Training data of `task` (every task with `None`) into train and validation: a seeded shuffle
/// (SplitMix64, so a seed means the same split everywhere), at least one validation episode when
/// there are two or more.
pub fn split(episodes: &[EpisodeMeta], task: Option<&str>, fraction: f64, seed: u64) -> Split {
    let mut ids: Vec<u32> = episodes
        .iter()
        .filter(|m| is_training_data(m) && task.is_none_or(|t| m.task == t))
        .map(|m| m.index)
        .collect();
    let mut rng = rand_xoshiro::SplitMix64::seed_from_u64(seed);
    // Fisher-Yates.
    for i in (1..ids.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        ids.swap(i, j);
    }
    let mut n_val = (ids.len() as f64 * fraction).round() as usize;
    if ids.len() >= 2 && fraction > 0.0 {
        n_val = n_val.clamp(1, ids.len() - 1);
    }
    let mut validation: Vec<u32> = ids[..n_val].to_vec();
    let mut train: Vec<u32> = ids[n_val..].to_vec();
    validation.sort_unstable();
    train.sort_unstable();
    Split {
        seed,
        validation_fraction: fraction,
        train,
        validation,
    }
}

/// A curator's decision; refused when the curator collected the episode (a second person
/// curates).
pub fn curate(
    meta: &mut EpisodeMeta,
    kept: bool,
    curator: &str,
    reason: &str,
) -> Result<(), String> {
    if curator.trim().is_empty() {
        return Err("a curation needs the curator's name".into());
    }
    if curator == meta.operator {
        return Err(format!(
            "episode {}: {curator} collected it; another person curates",
            meta.index
        ));
    }
    if !kept && reason.trim().is_empty() {
        return Err("removing an episode needs a reason".into());
    }
    meta.curation = Some(Curation {
        kept,
        reason: reason.to_string(),
        curator: curator.to_string(),
    });
    Ok(())
}
