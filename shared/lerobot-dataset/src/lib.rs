//! The LeRobot dataset format, version 3.0, as lerobot 0.4 reads it:
//!
//! - `meta/info.json`: [`Info`]: version, fps, totals, path templates, features;
//! - `meta/tasks.parquet`: the task strings as the pandas index, `task_index` as the column;
//! - `meta/episodes/chunk-000/file-000.parquet`: one row per episode (where its rows and video
//!   frames are, its tasks, its length, its statistics);
//! - `meta/stats.json`: min, max, mean, std, count, q01, q10, q50, q90, q99 per feature;
//! - `data/chunk-XXX/file-XXX.parquet`: one row per frame;
//! - `videos/<key>/chunk-XXX/file-XXX.mp4`: one stream per camera, frame k at k / fps.
//!
//! [`write::DatasetWriter`] makes one; [`read::Dataset`] opens one (ours or anyone's) and checks
//! what lerobot silently gets wrong: a `tasks.parquet` without its index, an `index` column that
//! is not the row position, timestamps off the 1 / fps grid, a length that disagrees with
//! `total_frames`. Video goes through the `ffmpeg` program ([`video`]), as lerobot's own encoder.

pub mod info;
pub mod read;
pub mod stats;
pub mod video;
pub mod write;

mod table;

pub use info::{CODEBASE_VERSION, Feature, Info};
pub use read::{Dataset, EpisodeEntry, Frames};
pub use video::VideoCodec;
pub use write::{DatasetWriter, EpisodeSummary, VectorFeature, VideoFeature};

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum LeRobotError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parquet { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: feature `{feature}`: {message}")]
    Feature {
        path: PathBuf,
        feature: String,
        message: String,
    },
    #[error("{path}: ffmpeg: {message}")]
    Video { path: PathBuf, message: String },
    #[error("{0}")]
    Usage(String),
}

pub type Result<T> = std::result::Result<T, LeRobotError>;

pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> LeRobotError + '_ {
    move |source| LeRobotError::Io {
        path: path.to_path_buf(),
        source,
    }
}
