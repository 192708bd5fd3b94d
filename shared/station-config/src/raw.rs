//! The station file exactly as written. Every value that a semantic check may reject keeps its
//! span so the error can name the line; integers are read as `i64` so that negative or oversized
//! values get our own message (naming the field) instead of a bare serde type error.

use std::collections::BTreeMap;

use serde::Deserialize;
use toml::Spanned;

use crate::{CameraSource, PixelFormat, RestartPolicy};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawFile {
    pub station: Spanned<RawStation>,
    #[serde(default)]
    pub service: Vec<Spanned<RawService>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawStation {
    pub name: Spanned<String>,
    pub iceoryx2_config: Spanned<String>,
    pub ipc_prefix: Option<Spanned<String>>,
    pub ipc_root: Option<Spanned<String>>,
    pub heartbeat_timeout_ms: Option<Spanned<i64>>,
    pub ready_timeout_ms: Option<Spanned<i64>>,
    pub stop_timeout_ms: Option<Spanned<i64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawService {
    pub name: Spanned<String>,
    pub binary: Spanned<String>,
    #[serde(default)]
    pub args: Vec<String>,
    pub env: Option<Spanned<BTreeMap<String, String>>>,
    pub depends_on: Option<Spanned<Vec<Spanned<String>>>>,
    #[serde(default)]
    pub critical: bool,
    #[serde(default)]
    pub cpu_affinity: Vec<Spanned<i64>>,
    pub rt_priority: Option<Spanned<i64>>,
    pub restart: Option<Spanned<RawRestart>>,
    pub camera: Option<Spanned<RawCamera>>,
    pub policy: Option<Spanned<RawPolicy>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawPolicy {
    pub checkpoint: Spanned<String>,
    pub chunk_budget_ms: Option<Spanned<i64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawRestart {
    pub policy: Option<RestartPolicy>,
    pub backoff_initial_ms: Option<Spanned<i64>>,
    pub backoff_max_ms: Option<Spanned<i64>>,
    pub max_restarts: Option<Spanned<i64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawCamera {
    pub name: Spanned<String>,
    pub source: CameraSource,
    pub width: Spanned<i64>,
    pub height: Spanned<i64>,
    /// serde's f64 also accepts a TOML integer, so `rate_hz = 30` works.
    pub rate_hz: Spanned<f64>,
    pub pixel_format: PixelFormat,
    pub max_readers: Option<Spanned<i64>>,
    /// The V4L2 device node, for `source = "v4l2"` only.
    pub device: Option<Spanned<String>>,
}
