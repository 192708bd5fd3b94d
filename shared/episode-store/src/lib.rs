//! The recorded episodes of a station, in one folder:
//!
//! - `episode_000007.mcap`: everything the recorder heard during the episode (written once, by
//!   the recorder, never touched again after it is finished);
//! - `episode_000007.json`: its [`EpisodeMeta`], the record of what the episode was (task,
//!   operator, kind, seed), how it went (label), whether it is kept (curation) and how the file
//!   ended (status). Labels and curation change it later; every write replaces it whole
//!   (written beside and renamed), so a crash leaves the old or the new one, never half.
//!
//! An episode whose metadata still says `recording` when no recorder writes it was cut short
//! (the recorder was killed, the machine lost power): [`Store::recover_interrupted`] marks it
//! `interrupted`; its MCAP file is readable up to the last flushed chunk.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not episode metadata: {source}")]
    Parse {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{dir}: no episode {index}")]
    NoEpisode { dir: PathBuf, index: u32 },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// How an episode's file ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FileStatus {
    /// The recorder is writing it (or was, when it died: see [`Store::recover_interrupted`]).
    Recording,
    /// Stopped and finished: summary and indexes written.
    Complete,
    /// The recorder died while writing it; readable up to the last flushed chunk.
    Interrupted,
}

/// The outcome of the task in the episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Label {
    #[default]
    Unlabelled,
    Success,
    Failure,
}

/// Whether the episode goes into training data, decided by a curator (not the collector).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Curation {
    pub kept: bool,
    pub reason: String,
    pub curator: String,
}

/// What the episode was, how it went, and what the file holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    pub index: u32,
    /// The MCAP file's name, in the same folder.
    pub file: String,
    pub station: String,
    pub task: String,
    /// The task config: the sim's scene and seed (which fix table, background, lighting,
    /// distractors and object poses), or what the operator noted for a real one.
    pub scene: Option<String>,
    pub sim_seed: Option<u64>,
    pub task_note: String,
    pub operator: String,
    /// `demonstration`, `self_correction` or `policy_rollout`.
    pub kind: String,
    /// For a self-correction episode: `unstable_grasp`, `no_grasp` or `misalignment`.
    pub staged_failure: Option<String>,
    /// The policy (its checkpoint) whose chunks were played, for a rollout.
    pub policy_id: Option<String>,
    pub label: Label,
    pub label_note: String,
    /// Marked discarded by the operator when it ended: dataset tools leave it out.
    pub discarded: bool,
    pub curation: Option<Curation>,
    pub status: FileStatus,
    /// Wall clock (ns since the Unix epoch) and CLOCK_MONOTONIC (ns) at the start: the file's
    /// one anchor between the station's monotonic stamps and calendar time.
    pub started_unix_ns: u64,
    pub started_monotonic_ns: u64,
    pub ended_unix_ns: Option<u64>,
    /// Why it ended when not by a stop event (disk almost full, shutdown, a new start).
    pub end_reason: Option<String>,
    /// Messages written, per topic.
    pub messages: BTreeMap<String, u64>,
    /// Messages that reached the recorder's topics and were not recorded (a queue overflowed:
    /// gaps in `seq`; a write that failed), per topic. Zero everywhere for a clean recording.
    pub samples_lost: BTreeMap<String, u64>,
    /// Bytes of the MCAP file when it was finished.
    pub bytes: u64,
    /// The latency trace of each chunk of the live policy received during the episode.
    #[serde(default)]
    pub chunk_latency: Vec<ChunkLatency>,
    /// The sim's task config of the episode, as its scene and seed drew it.
    #[serde(default)]
    pub task_config: Option<TaskConfigRecord>,
    /// The sim's judgement of the task as the episode ended (`sim/task/outcome/v1`).
    #[serde(default)]
    pub sim_outcome: Option<SimOutcomeRecord>,
}

/// How a simulated episode went, as the sim measured it: its verdict (`succeeded`, `not_yet`,
/// `no_task`) and, if no success, the failure (`no_grasp`, `unstable_grasp`, `misalignment`,
/// `rough_placement`, `not_released`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimOutcomeRecord {
    pub verdict: String,
    pub failure: Option<String>,
    /// The sim step it was measured at (ms of sim time since the reset).
    pub sim_step: u64,
    pub object_pos_m: [f64; 3],
    pub max_lift_m: f64,
    pub impact_speed_m_s: f64,
}

impl SimOutcomeRecord {
    pub fn succeeded(&self) -> bool {
        self.verdict == "succeeded"
    }
}

/// A task config (the paper's: table, background, lighting) and the episode's distractors, in
/// words a person can compare (names, colours as rgb, angles in degrees, sizes in cm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskConfigRecord {
    pub table: String,
    pub background: String,
    pub lighting: String,
    pub distractors: Vec<String>,
}

impl TaskConfigRecord {
    /// The config without the distractors (which change from episode to episode).
    pub fn config(&self) -> String {
        format!(
            "table {}, floor {}, light {}",
            self.table, self.background, self.lighting
        )
    }
}

/// Where the time of one policy chunk went, from the camera exposure it saw to the executor
/// playing its first action (ms).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkLatency {
    pub chunk_seq: u64,
    pub policy_instance: u64,
    /// Newest observation (camera exposure / state) to the chunk's publication.
    pub exposure_to_publish_ms: f64,
    /// The policy's own inference time (encode + denoise).
    pub inference_ms: f64,
    /// Publication to the recorder taking it (a reader like the executor).
    pub publish_to_receive_ms: f64,
    /// The chunk taken to the executor's status first showing it played (includes the wait for
    /// its first action's slot on the 15 Hz grid); `None` if it never played.
    pub receive_to_first_played_ms: Option<f64>,
    pub exposure_to_first_played_ms: Option<f64>,
}

impl EpisodeMeta {
    /// A demonstration of `task` about to be recorded as episode `index` of `station`, started
    /// at the given clocks: unlabelled, uncurated, nothing written yet. Callers fill in the rest
    /// with struct update syntax.
    pub fn recording(
        index: u32,
        station: &str,
        task: &str,
        started_unix_ns: u64,
        started_monotonic_ns: u64,
    ) -> Self {
        Self {
            index,
            file: format!("{}.mcap", stem(index)),
            station: station.to_string(),
            task: task.to_string(),
            scene: None,
            sim_seed: None,
            task_note: String::new(),
            operator: String::new(),
            kind: "demonstration".into(),
            staged_failure: None,
            policy_id: None,
            label: Label::Unlabelled,
            label_note: String::new(),
            discarded: false,
            curation: None,
            status: FileStatus::Recording,
            started_unix_ns,
            started_monotonic_ns,
            ended_unix_ns: None,
            end_reason: None,
            messages: BTreeMap::new(),
            samples_lost: BTreeMap::new(),
            bytes: 0,
            chunk_latency: Vec::new(),
            task_config: None,
            sim_outcome: None,
        }
    }

    pub fn total_lost(&self) -> u64 {
        self.samples_lost.values().sum()
    }
}

/// One folder of episodes.
#[derive(Debug, Clone)]
pub struct Store {
    dir: PathBuf,
}

/// `episode_000007`.
pub fn stem(index: u32) -> String {
    format!("episode_{index:06}")
}

fn index_of(name: &str) -> Option<u32> {
    let rest = name.strip_prefix("episode_")?;
    let digits = rest.split('.').next()?;
    if digits.len() != 6 {
        return None;
    }
    digits.parse().ok()
}

impl Store {
    /// The folder, created if missing.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        Ok(Self {
            dir: dir.to_path_buf(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn mcap_path(&self, index: u32) -> PathBuf {
        self.dir.join(format!("{}.mcap", stem(index)))
    }

    pub fn meta_path(&self, index: u32) -> PathBuf {
        self.dir.join(format!("{}.json", stem(index)))
    }

    /// The indexes of every episode that has a file or metadata, ascending.
    pub fn indexes(&self) -> Result<Vec<u32>, StoreError> {
        let mut out: Vec<u32> = std::fs::read_dir(&self.dir)
            .map_err(io(&self.dir))?
            .filter_map(|e| e.ok())
            .filter_map(|e| index_of(&e.file_name().to_string_lossy()))
            .collect();
        out.sort_unstable();
        out.dedup();
        Ok(out)
    }

    /// The index a new episode gets: one past every episode there is, so nothing is overwritten.
    pub fn next_index(&self) -> Result<u32, StoreError> {
        Ok(self.indexes()?.last().map_or(1, |i| i + 1))
    }

    pub fn load(&self, index: u32) -> Result<EpisodeMeta, StoreError> {
        let path = self.meta_path(index);
        let text = match std::fs::read_to_string(&path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(StoreError::NoEpisode {
                    dir: self.dir.clone(),
                    index,
                });
            }
            r => r.map_err(io(&path))?,
        };
        serde_json::from_str(&text).map_err(|source| StoreError::Parse { path, source })
    }

    /// Writes the metadata whole: beside, then renamed over the old.
    pub fn save(&self, meta: &EpisodeMeta) -> Result<(), StoreError> {
        let path = self.meta_path(meta.index);
        let tmp = path.with_extension("json.tmp");
        // Serialising a struct of strings, numbers and maps cannot fail.
        let text = serde_json::to_string_pretty(meta).expect("episode metadata serialises");
        std::fs::write(&tmp, text + "\n").map_err(io(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io(&path))
    }

    /// Marks every episode still `recording` as `interrupted` (call it before writing, when no
    /// other recorder writes this folder). Returns their indexes.
    pub fn recover_interrupted(&self) -> Result<Vec<u32>, StoreError> {
        let mut out = Vec::new();
        for index in self.indexes()? {
            let mut meta = match self.load(index) {
                Ok(m) => m,
                // An MCAP file without metadata is not ours to touch.
                Err(StoreError::NoEpisode { .. }) => continue,
                Err(e) => return Err(e),
            };
            if meta.status == FileStatus::Recording {
                meta.status = FileStatus::Interrupted;
                meta.end_reason = Some("the recorder stopped while writing it".into());
                meta.bytes = std::fs::metadata(self.mcap_path(index)).map_or(0, |m| m.len());
                self.save(&meta)?;
                out.push(index);
            }
        }
        Ok(out)
    }

    /// Every episode's metadata, ascending.
    pub fn list(&self) -> Result<Vec<EpisodeMeta>, StoreError> {
        let mut out = Vec::new();
        for index in self.indexes()? {
            match self.load(index) {
                Ok(m) => out.push(m),
                Err(StoreError::NoEpisode { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("episode-store-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn meta(index: u32) -> EpisodeMeta {
        EpisodeMeta {
            scene: Some("bread".into()),
            sim_seed: Some(3),
            operator: "ana".into(),
            ..EpisodeMeta::recording(index, "t", "bread", 1, 2)
        }
    }

    #[test]
    fn indexes_continue_past_every_file_and_interrupted_ones_are_marked() {
        let dir = temp_dir("idx");
        let store = Store::open(&dir).unwrap();
        assert_eq!(store.next_index().unwrap(), 1);
        store.save(&meta(1)).unwrap();
        let mut done = meta(2);
        done.status = FileStatus::Complete;
        store.save(&done).unwrap();
        // A stray MCAP file without metadata still takes its number.
        std::fs::write(store.mcap_path(5), b"x").unwrap();
        std::fs::write(dir.join("notes.txt"), b"x").unwrap();
        assert_eq!(store.indexes().unwrap(), [1, 2, 5]);
        assert_eq!(store.next_index().unwrap(), 6);

        assert_eq!(store.recover_interrupted().unwrap(), [1]);
        assert_eq!(store.load(1).unwrap().status, FileStatus::Interrupted);
        assert_eq!(
            store.load(2).unwrap(),
            done,
            "a finished episode is left alone"
        );
        assert!(store.recover_interrupted().unwrap().is_empty());
        assert!(matches!(
            store.load(4),
            Err(StoreError::NoEpisode { index: 4, .. })
        ));
        std::fs::write(store.meta_path(7), b"{").unwrap();
        assert!(matches!(store.load(7), Err(StoreError::Parse { .. })));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
