//! One episode's MCAP file (docs/architecture.md section 10): [`write`] makes it as the recorder
//! does (and as `dataset import` does, with the same writer, so an imported episode is a recorded
//! one); [`read`] reads back the streams a dataset needs, on the samples' own stamps.

pub mod read;
pub mod write;

pub use read::Recording;
pub use write::{ClockAnchor, EpisodeFile};

#[derive(Debug, thiserror::Error)]
pub enum EpisodeFileError {
    #[error("{0}")]
    Store(#[from] episode_store::StoreError),
    #[error("{path}: {message}")]
    Write {
        path: std::path::PathBuf,
        message: String,
    },
    #[error("{topic}: cannot encode: {message}")]
    Encode { topic: String, message: String },
}
