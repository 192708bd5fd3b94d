//! `meta/info.json` and the paths it templates.

use crate::{LeRobotError, Result, io_err};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub const CODEBASE_VERSION: &str = "v3.0";
pub const INFO_PATH: &str = "meta/info.json";
pub const STATS_PATH: &str = "meta/stats.json";
pub const TASKS_PATH: &str = "meta/tasks.parquet";
pub const EPISODES_PATH: &str = "meta/episodes/chunk-000/file-000.parquet";
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
/// Files per chunk folder, as lerobot's default.
pub const CHUNKS_SIZE: u64 = 1000;
pub const DATA_FILES_SIZE_IN_MB: u64 = 100;
pub const VIDEO_FILES_SIZE_IN_MB: u64 = 200;

/// The bookkeeping columns every LeRobot dataset has, beside its own features.
pub const DEFAULT_FEATURES: [(&str, &str); 5] = [
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
];

/// One feature: `dtype` is `float32`, `int64`, ..., or `video` / `image` for cameras (then
/// `shape` is height, width, channels).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    #[serde(default)]
    pub names: Option<serde_json::Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<serde_json::Value>,
}

impl Feature {
    pub fn is_video(&self) -> bool {
        self.dtype == "video"
    }
    /// Numbers in one row of a non-camera feature.
    pub fn width(&self) -> usize {
        self.shape.iter().product()
    }
    /// The names of a vector feature's entries, in either of lerobot's spellings (a list, or a
    /// dict whose one value is the list).
    pub fn entry_names(&self) -> Option<Vec<String>> {
        let list = match self.names.as_ref()? {
            serde_json::Value::Array(a) => a,
            serde_json::Value::Object(o) if o.len() == 1 => o.values().next()?.as_array()?,
            _ => return None,
        };
        list.iter().map(|v| v.as_str().map(str::to_string)).collect()
    }
}

/// `meta/info.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    pub robot_type: Option<String>,
    pub total_episodes: u64,
    pub total_frames: u64,
    pub total_tasks: u64,
    pub chunks_size: u64,
    #[serde(default = "default_data_mb")]
    pub data_files_size_in_mb: u64,
    #[serde(default = "default_video_mb")]
    pub video_files_size_in_mb: u64,
    pub fps: u32,
    #[serde(default)]
    pub splits: BTreeMap<String, String>,
    pub data_path: String,
    pub video_path: Option<String>,
    /// In file order (serde_json's `preserve_order` is not needed: lerobot reads it as a dict).
    pub features: BTreeMap<String, Feature>,
}

fn default_data_mb() -> u64 {
    DATA_FILES_SIZE_IN_MB
}
fn default_video_mb() -> u64 {
    VIDEO_FILES_SIZE_IN_MB
}

impl Info {
    pub fn load(root: &Path) -> Result<Self> {
        let path = root.join(INFO_PATH);
        let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
        let info: Info = serde_json::from_str(&text).map_err(|e| LeRobotError::Invalid {
            path: path.clone(),
            message: format!("not a LeRobot info.json: {e}"),
        })?;
        if info.codebase_version != CODEBASE_VERSION {
            return Err(LeRobotError::Invalid {
                path,
                message: format!(
                    "codebase_version {:?}: only {CODEBASE_VERSION} is read (convert older datasets with lerobot's converter)",
                    info.codebase_version
                ),
            });
        }
        if info.fps == 0 {
            return Err(LeRobotError::Invalid {
                path,
                message: "fps is 0".into(),
            });
        }
        Ok(info)
    }

    pub fn video_keys(&self) -> Vec<String> {
        self.features
            .iter()
            .filter(|(_, f)| f.is_video())
            .map(|(k, _)| k.clone())
            .collect()
    }

    pub fn data_file(&self, root: &Path, chunk: u64, file: u64) -> PathBuf {
        root.join(fill(&self.data_path, None, chunk, file))
    }

    pub fn video_file(&self, root: &Path, key: &str, chunk: u64, file: u64) -> Option<PathBuf> {
        Some(root.join(fill(self.video_path.as_ref()?, Some(key), chunk, file)))
    }
}

/// Fills lerobot's Python format template (`{chunk_index:03d}`, `{file_index:03d}`,
/// `{video_key}`).
pub fn fill(template: &str, video_key: Option<&str>, chunk: u64, file: u64) -> String {
    let mut s = template
        .replace("{chunk_index:03d}", &format!("{chunk:03}"))
        .replace("{file_index:03d}", &format!("{file:03}"))
        .replace("{chunk_index}", &chunk.to_string())
        .replace("{file_index}", &file.to_string());
    if let Some(k) = video_key {
        s = s.replace("{video_key}", k);
    }
    s
}

/// The (chunk, file) of the `n`-th file of a kind: 1000 files a chunk.
pub fn chunk_file(n: u64, chunks_size: u64) -> (u64, u64) {
    (n / chunks_size, n % chunks_size)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_fill_as_python_format_does() {
        assert_eq!(fill(DATA_PATH, None, 0, 7), "data/chunk-000/file-007.parquet");
        assert_eq!(
            fill(VIDEO_PATH, Some("observation.images.top"), 1, 23),
            "videos/observation.images.top/chunk-001/file-023.mp4"
        );
        assert_eq!(chunk_file(1003, 1000), (1, 3));
    }

    #[test]
    fn names_read_in_both_spellings() {
        let f: Feature = serde_json::from_str(
            r#"{"dtype":"float32","shape":[2],"names":{"motors":["a","b"]}}"#,
        )
        .unwrap();
        assert_eq!(f.entry_names().unwrap(), vec!["a", "b"]);
        let f: Feature =
            serde_json::from_str(r#"{"dtype":"float32","shape":[2],"names":["a","b"]}"#).unwrap();
        assert_eq!(f.entry_names().unwrap(), vec!["a", "b"]);
    }
}
