//! The recorder (docs/architecture.md section 10): every episode the station runs
//! goes to disk as one MCAP file, with its metadata beside it (`episode-store`).
//!
//! - [`taps`]: one input per topic of the station's graph that the recorder reads (frames read
//!   in place), with a `seq` gap check that counts every lost sample;
//! - [`episode`]: the MCAP file of one episode (chunked, zstd or lz4, flushed at least every
//!   `flush_ms`, summary and indexes at the end; frames as `foxglove.RawImage`, poses as
//!   `foxglove.FrameTransform`, every message as JSON Foxglove can plot);
//! - [`jpeg`]: the cameras recorded as `foxglove.CompressedImage`, encoded on a worker thread;
//! - [`service`]: episode events (start, stop, label, discard), the disk-space guard, the
//!   status, on the service lifecycle.

/// The episode file, written by the shared writer (`dataset import` uses it too).
pub use episode_mcap::write as episode;
pub mod jpeg;
pub mod service;
pub mod taps;
pub mod task_config;

pub use service::Recorder;

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("recorder: {0}")]
    Ipc(#[from] station_ipc::IpcError),
    #[error("recorder: {0}")]
    Store(#[from] episode_store::StoreError),
    #[error("recorder: {0}")]
    Episode(#[from] episode_mcap::EpisodeFileError),
    #[error("recorder: {path}: {message}")]
    Write {
        path: std::path::PathBuf,
        message: String,
    },
    #[error("recorder: {topic}: cannot encode: {message}")]
    Encode { topic: String, message: String },
}
