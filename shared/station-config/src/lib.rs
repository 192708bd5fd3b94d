//! The station file: which services the orchestrator runs, how, and with which cameras.
//!
//! [`Station::load`] parses and fully validates the file and returns the first problem found as a
//! single [`ConfigError`] naming the file, line, column and dotted field path.

mod arm_robot;
mod graph;
mod locate;
mod overlay;
mod raw;
mod tables;

pub use graph::{Graph, GraphEdge, GraphNode, TopicInstance};
pub use overlay::OverlayError;
pub use station_msgs::roles::Role;
pub use tables::*;

use std::collections::BTreeMap;
use std::net::IpAddr;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use toml::Spanned;

use raw::{RawCamera, RawFile, RawPolicy, RawRestart, RawService, RawStation};
use station_msgs::roles::Role as RoleKind;

/// The longest path a Unix socket may have (`sun_path` holds 108 bytes with its NUL).
pub const UNIX_SOCKET_PATH_MAX: usize = 107;
/// The longest name iceoryx2 gives an event socket after the prefix: a u128 in decimal (39
/// digits) and `.event`.
pub const EVENT_SOCKET_NAME_MAX: usize = 39 + ".event".len();

/// A validated station file. Paths are absolute.
#[derive(Debug, Clone, PartialEq)]
pub struct Station {
    /// The station file itself.
    pub path: PathBuf,
    /// The overlay laid over it ([`Station::load_with_overlay`]), absolute; every process of
    /// the station loads the file with the same overlay.
    pub overlay: Option<PathBuf>,
    /// Its directory: relative paths in the file resolve against it.
    pub dir: PathBuf,
    pub name: String,
    pub iceoryx2_config: PathBuf,
    /// Prefix of every shared-memory file.
    pub ipc_prefix: String,
    pub ipc_root: PathBuf,
    pub heartbeat_timeout: Duration,
    pub ready_timeout: Duration,
    /// Grace between SIGTERM and SIGKILL.
    pub stop_timeout: Duration,
    /// `[station] rt_required`: a service with `rt_priority > 0` whose SCHED_FIFO or mlockall
    /// the kernel refuses fails to start (default false: it runs with a warning).
    pub rt_required: bool,
    /// The simulated world (`[station] scene`): read by the sim and by every `sim` camera, so
    /// they cannot disagree. `None` in a station without either.
    pub scene: Option<Scene>,
    /// In file order.
    pub services: Vec<ServiceSpec>,
    /// Indices into `services`, dependencies first; otherwise file order.
    pub start_order: Vec<usize>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ServiceSpec {
    pub name: String,
    /// What the service does: its ports in the graph and which role table it reads.
    pub role: Role,
    /// Resolved, absolute, an executable file when loaded.
    pub binary: PathBuf,
    /// Arguments of an `external` service; empty for every other role (they read their table).
    pub args: Vec<String>,
    pub env: BTreeMap<String, String>,
    pub depends_on: Vec<String>,
    pub critical: bool,
    pub cpu_affinity: Vec<usize>,
    /// 0 = normal scheduling, 1..=99 = SCHED_FIFO priority.
    pub rt_priority: u8,
    pub restart: RestartSpec,
    /// Present: this service is a camera grabber.
    pub camera: Option<CameraSpec>,
    /// Present: this service is a policy server, started with `--checkpoint <dir> --instance <N>`
    /// and hot-swappable (`orchestrator swap`). At most one service of a station has one: the
    /// executor follows one live instance on one chunk topic.
    pub policy: Option<PolicySpec>,
    /// `[service.sim]`; present (defaults filled in) for every service of role `sim`.
    pub sim: Option<SimSpec>,
    /// `[service.arm]`; present for every service of role `arm`.
    pub arm: Option<ArmSpec>,
    /// `[service.hand]`; present for every service of role `hand`.
    pub hand: Option<HandSpec>,
    /// `[service.executor]`; present for every service of role `executor`.
    pub executor: Option<ExecutorSpec>,
    /// `[service.recorder]`; present for every service of role `recorder`.
    pub recorder: Option<RecorderSpec>,
    /// `[service.viewer]`; present for every service of role `viewer`.
    pub viewer: Option<ViewerSpec>,
    /// `[service.teleop]`; present for every service of role `teleop`.
    pub teleop: Option<TeleopSpec>,
}

/// The `[service.policy]` table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PolicySpec {
    /// The checkpoint directory the station starts with; absolute, existed when loaded.
    pub checkpoint: PathBuf,
    /// Longest inference (one chunk) a new instance may show at warm-up to be swapped in.
    pub chunk_budget: Duration,
    pub device: PolicyDevice,
    pub dtype: PolicyDtype,
    /// Encode each new frame as it arrives, between requests, instead of at the request.
    pub pre_encode: bool,
    /// Chunks computed (and timed) before the server reports ready.
    pub warmup: usize,
    /// Seed of the sampler's noise.
    pub noise_seed: u64,
    /// A request is answered only from frames younger than this.
    pub max_frame_age: Duration,
    /// How long a request waits for frames exposed after it was sent.
    pub fresh_frame: Duration,
}

/// 10 actions at 15 Hz: the executor asks for the next chunk after action 10, so an answer
/// slower than this arrives after the previous chunk's overlap has begun to run out.
pub const DEFAULT_CHUNK_BUDGET_MS: u64 = 667;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RestartSpec {
    pub policy: RestartPolicy,
    pub backoff_initial: Duration,
    pub backoff_max: Duration,
    pub max_restarts: u32,
}

impl Default for RestartSpec {
    fn default() -> Self {
        RestartSpec {
            policy: RestartPolicy::OnFailure,
            backoff_initial: Duration::from_millis(100),
            backoff_max: Duration::from_millis(5000),
            max_restarts: 10,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    Never,
    OnFailure,
    Always,
}

#[derive(Debug, Clone, PartialEq)]
pub struct CameraSpec {
    pub name: String,
    pub source: CameraSource,
    pub width: u32,
    pub height: u32,
    pub rate_hz: f64,
    pub pixel_format: PixelFormat,
    /// Subscribers the frame topic admits; sizes shared memory.
    pub max_readers: usize,
    /// The V4L2 device node (`/dev/video0`) of a `v4l2` camera; `None` for other sources.
    pub device: Option<PathBuf>,
}

impl CameraSpec {
    /// Bytes of one frame's pixels.
    pub fn frame_bytes(&self) -> usize {
        self.width as usize * self.height as usize * self.pixel_format.bytes_per_pixel()
    }

    /// Time between frames.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.rate_hz)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraSource {
    /// A generated moving test pattern.
    Synthetic,
    /// A V4L2 (UVC) camera streaming MJPEG, decoded to `pixel_format`.
    V4l2,
    /// Rendered from the simulated world (MuJoCo, offscreen) at the camera's pose in the model.
    Sim,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelFormat {
    Rgb8,
    Bgr8,
    Gray8,
}

impl PixelFormat {
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
            PixelFormat::Gray8 => 1,
        }
    }
}

/// The first problem found in a station file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}:{column}: {field}: {message}")]
pub struct ConfigError {
    pub file: PathBuf,
    /// 1-based; 0 if unknown (e.g. the file could not be read).
    pub line: usize,
    pub column: usize,
    /// Dotted path like "service[2].camera.rate_hz" (0-based index), "(file)" or "(syntax)".
    pub field: String,
    pub message: String,
}

impl Station {
    /// Reads and validates `path`. Bare binary names are looked up in `binary_dirs`, then `$PATH`.
    pub fn load(path: &Path, binary_dirs: &[PathBuf]) -> Result<Station, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| file_error(path, format!("cannot read: {e}")))?;
        Station::parse(&text, path, binary_dirs)
    }

    /// [`Station::load`] with `overlay` (a TOML file of the station file's shape, see the
    /// `overlay` module) laid over the file first: each key the overlay gives replaces the file's
    /// whole. Relative paths still resolve against the station file's directory. An error in
    /// the merged station names its field; its line and column are 0 (they would point into
    /// neither file).
    pub fn load_with_overlay(
        path: &Path,
        overlay: Option<&Path>,
        binary_dirs: &[PathBuf],
    ) -> Result<Station, ConfigError> {
        let Some(overlay_path) = overlay else {
            return Station::load(path, binary_dirs);
        };
        let text = std::fs::read_to_string(path)
            .map_err(|e| file_error(path, format!("cannot read: {e}")))?;
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            let cx = Cx {
                file: path,
                text: &text,
                dir: Path::new("/"),
                binary_dirs,
            };
            cx.toml_error(&e, "(syntax)")
        })?;
        let overlay_text = std::fs::read_to_string(overlay_path)
            .map_err(|e| file_error(overlay_path, format!("cannot read the overlay: {e}")))?;
        overlay::apply(&mut table, &overlay_text, overlay_path).map_err(|e| match e {
            OverlayError::Read { message, .. } => file_error(overlay_path, message),
            OverlayError::Field { field, message, .. } => ConfigError {
                file: overlay_path.to_path_buf(),
                line: 0,
                column: 0,
                field,
                message,
            },
        })?;
        // The merged table is always serialisable: it was parsed from TOML.
        let merged = toml::to_string(&table).expect("a parsed TOML table serialises");
        let mut station = Station::parse(&merged, path, binary_dirs).map_err(|mut e| {
            (e.line, e.column) = (0, 0);
            e.message = format!(
                "{} (with the overlay {})",
                e.message,
                overlay_path.display()
            );
            e
        })?;
        let abs = std::path::absolute(overlay_path)
            .map_err(|e| file_error(overlay_path, format!("bad path: {e}")))?;
        station.overlay = Some(abs);
        Ok(station)
    }

    /// Validates `text` as if it were the contents of `path` (used for messages and relative paths).
    pub fn parse(text: &str, path: &Path, binary_dirs: &[PathBuf]) -> Result<Station, ConfigError> {
        let abs =
            std::path::absolute(path).map_err(|e| file_error(path, format!("bad path: {e}")))?;
        let dir = abs
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("/"));
        let cx = Cx {
            file: path,
            text,
            dir: &dir,
            binary_dirs,
        };

        // Syntax first, so that its errors are told apart from schema errors.
        if let Err(e) = text.parse::<toml::Table>() {
            return Err(cx.toml_error(&e, "(syntax)"));
        }
        let raw: RawFile = toml::from_str(text).map_err(|e| cx.toml_error(&e, "(file)"))?;
        cx.station(raw, abs.clone())
    }

    pub fn service(&self, name: &str) -> Option<&ServiceSpec> {
        self.services.iter().find(|s| s.name == name)
    }

    /// Every camera service with its camera, in file order.
    pub fn cameras(&self) -> impl Iterator<Item = (&ServiceSpec, &CameraSpec)> {
        self.services
            .iter()
            .filter_map(|s| s.camera.as_ref().map(|c| (s, c)))
    }
}

fn file_error(path: &Path, message: String) -> ConfigError {
    ConfigError {
        file: path.to_path_buf(),
        line: 0,
        column: 0,
        field: "(file)".into(),
        message,
    }
}

/// What validation needs besides the raw values.
struct Cx<'a> {
    file: &'a Path,
    text: &'a str,
    dir: &'a Path,
    binary_dirs: &'a [PathBuf],
}

type Res<T> = Result<T, ConfigError>;

impl Cx<'_> {
    fn err(
        &self,
        span: Range<usize>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> ConfigError {
        let (line, column) = locate::line_col(self.text, span.start);
        ConfigError {
            file: self.file.into(),
            line,
            column,
            field: field.into(),
            message: message.into(),
        }
    }

    /// toml's message (first line only) at its span, with the field path rebuilt from the text.
    fn toml_error(&self, e: &toml::de::Error, fallback: &str) -> ConfigError {
        let message = e
            .message()
            .lines()
            .next()
            .unwrap_or("invalid TOML")
            .to_string();
        let Some(span) = e.span() else {
            return ConfigError {
                file: self.file.into(),
                line: 0,
                column: 0,
                field: fallback.into(),
                message,
            };
        };
        // toml points a missing top-level table at an empty span; anything else at its table.
        let root = span.is_empty() && message.starts_with("missing field");
        let mut field = if root {
            String::new()
        } else {
            locate::field_at(self.text, span.start)
        };
        if let Some(name) = locate::named_field(&message) {
            // An unknown table's header already ends with its own name.
            if field.rsplit('.').next() != Some(name) {
                field = if field.is_empty() {
                    name.to_string()
                } else {
                    format!("{field}.{name}")
                };
            }
        }
        if field.is_empty() {
            field = fallback.into();
        }
        self.err(span, field, message)
    }

    /// An integer in `min..=max`.
    fn int(&self, v: &Spanned<i64>, field: &str, min: i64, max: i64) -> Res<i64> {
        let n = *v.get_ref();
        if (min..=max).contains(&n) {
            return Ok(n);
        }
        // Huge upper bounds only stand for the type's range: name them only when exceeded.
        let want = match (min, max) {
            (_, ..=0xFFFF) => format!("must be between {min} and {max}"),
            _ if n > max => format!("must be <= {max}"),
            (1, _) => "must be > 0".to_string(),
            _ => format!("must be >= {min}"),
        };
        Err(self.err(v.span(), field, format!("{want}, got {n}")))
    }

    fn millis(&self, v: &Option<Spanned<i64>>, field: &str, default: u64) -> Res<Duration> {
        Ok(Duration::from_millis(match v {
            Some(v) => self.int(v, field, 1, i64::MAX)? as u64,
            None => default,
        }))
    }

    /// A name made only of `allowed` characters, 1..=max_len long.
    fn name(
        &self,
        v: &Spanned<String>,
        field: &str,
        allowed: fn(char) -> bool,
        chars: &str,
        max_len: usize,
    ) -> Res<String> {
        let s = v.get_ref();
        if s.is_empty() || !s.chars().all(allowed) {
            return Err(self.err(
                v.span(),
                field,
                format!("`{s}` must be non-empty and use only {chars}"),
            ));
        }
        if s.len() > max_len {
            return Err(self.err(
                v.span(),
                field,
                format!("`{s}` is longer than {max_len} characters"),
            ));
        }
        Ok(s.clone())
    }

    /// Relative to the station file's directory unless absolute.
    fn relative(&self, p: &str) -> PathBuf {
        // Re-collecting the components drops `.` segments ("dir/./x" -> "dir/x").
        self.dir.join(p).components().collect()
    }

    fn station(&self, raw: RawFile, path: PathBuf) -> Res<Station> {
        let st: &RawStation = raw.station.get_ref();
        let name = self.name(
            &st.name,
            "station.name",
            |c| matches!(c, 'a'..='z' | '0'..='9' | '_' | '-'),
            "[a-z0-9_-]",
            usize::MAX,
        )?;

        let ice = &st.iceoryx2_config;
        if ice.get_ref().is_empty() {
            return Err(self.err(ice.span(), "station.iceoryx2_config", "must name a file"));
        }
        let iceoryx2_config = self.relative(ice.get_ref());
        if !iceoryx2_config.is_file() {
            let msg = format!("file {} does not exist", iceoryx2_config.display());
            return Err(self.err(ice.span(), "station.iceoryx2_config", msg));
        }

        let ipc_prefix = match &st.ipc_prefix {
            Some(p) => self.name(
                p,
                "station.ipc_prefix",
                |c| c.is_ascii_alphanumeric() || c == '_',
                "[A-Za-z0-9_]",
                32,
            )?,
            None => "iox2_".to_string(),
        };
        let ipc_root = match &st.ipc_root {
            Some(r) if r.get_ref().is_empty() => {
                return Err(self.err(r.span(), "station.ipc_root", "must name a directory"));
            }
            Some(r) => {
                let root = self.relative(r.get_ref());
                // iceoryx2 names its event sockets `<ipc_root>/<ipc_prefix><id>.event`, the id a
                // u128 in decimal, and a Unix socket's path holds at most 107 bytes: past that
                // the controllers cannot open their listeners and the station never comes up.
                let longest = root.as_os_str().len() + 1 + ipc_prefix.len() + EVENT_SOCKET_NAME_MAX;
                if longest > UNIX_SOCKET_PATH_MAX {
                    let msg = format!(
                        "{} is {} bytes long: with ipc_prefix {ipc_prefix:?} the station's event \
                         sockets would have paths of up to {longest} bytes, and a Unix socket's \
                         path holds at most {UNIX_SOCKET_PATH_MAX}; choose a directory of at most \
                         {} bytes",
                        root.display(),
                        root.as_os_str().len(),
                        UNIX_SOCKET_PATH_MAX - 1 - ipc_prefix.len() - EVENT_SOCKET_NAME_MAX
                    );
                    return Err(self.err(r.span(), "station.ipc_root", msg));
                }
                root
            }
            None => PathBuf::from("/tmp/iceoryx2"),
        };
        let heartbeat_timeout = self.millis(
            &st.heartbeat_timeout_ms,
            "station.heartbeat_timeout_ms",
            1000,
        )?;
        let ready_timeout =
            self.millis(&st.ready_timeout_ms, "station.ready_timeout_ms", 10_000)?;
        let stop_timeout = self.millis(&st.stop_timeout_ms, "station.stop_timeout_ms", 3000)?;
        let rt_required = st.rt_required.as_ref().is_some_and(|r| *r.get_ref());
        let scene = st.scene.as_ref().map(|s| *s.get_ref());

        let mut services: Vec<ServiceSpec> = Vec::with_capacity(raw.service.len());
        for (i, s) in raw.service.iter().enumerate() {
            let spec = self.service(i, s.get_ref())?;
            if services.iter().any(|o| o.name == spec.name) {
                let msg = format!("service `{}` is defined twice", spec.name);
                return Err(self.err(s.get_ref().name.span(), format!("service[{i}].name"), msg));
            }
            if let (Some(cam), Some(raw_cam)) = (&spec.camera, &s.get_ref().camera)
                && let Some(other) = services
                    .iter()
                    .find(|o| o.camera.as_ref().is_some_and(|c| c.name == cam.name))
            {
                let msg = format!(
                    "camera `{}` is already used by service `{}`",
                    cam.name, other.name
                );
                return Err(self.err(
                    raw_cam.get_ref().name.span(),
                    format!("service[{i}].camera.name"),
                    msg,
                ));
            }
            if let (Some(_), Some(raw_policy)) = (&spec.policy, &s.get_ref().policy)
                && let Some(other) = services.iter().find(|o| o.policy.is_some())
            {
                let msg = format!(
                    "service `{}` is already the station's policy: one live policy instance is played",
                    other.name
                );
                return Err(self.err(raw_policy.span(), format!("service[{i}].policy"), msg));
            }
            services.push(spec);
        }
        let start_order = self.start_order(&raw.service, &services)?;
        if let Some(r) = &st.rt_required
            && *r.get_ref()
            && services.iter().all(|s| s.rt_priority == 0)
        {
            return Err(self.err(
                r.span(),
                "station.rt_required",
                "is true, but no service sets rt_priority > 0: there is no real-time set-up to require",
            ));
        }
        self.scene_users(&raw, scene, &services)?;
        self.recorder_cameras(&raw, &services)?;

        let station = Station {
            dir: path
                .parent()
                .map(Path::to_path_buf)
                .unwrap_or_else(|| PathBuf::from("/")),
            path,
            overlay: None,
            name,
            iceoryx2_config,
            ipc_prefix,
            ipc_root,
            heartbeat_timeout,
            ready_timeout,
            stop_timeout,
            rt_required,
            scene,
            services,
            start_order,
        };
        // The data-flow graph last: it needs every service's role and backend.
        graph::check(&station).map_err(|e| {
            let s = raw.service[e.service].get_ref();
            let span = s.role.as_ref().map_or(s.name.span(), |r| r.span());
            self.err(span, format!("service[{}].role", e.service), e.message)
        })?;
        Ok(station)
    }

    /// A recorder's `jpeg_cameras` are cameras of this station.
    fn recorder_cameras(&self, raw: &RawFile, services: &[ServiceSpec]) -> Res<()> {
        let cameras: Vec<&str> = services
            .iter()
            .filter_map(|s| s.camera.as_ref().map(|c| c.name.as_str()))
            .collect();
        for (i, s) in raw.service.iter().enumerate() {
            let Some(rec) = &s.get_ref().recorder else {
                continue;
            };
            for name in rec.get_ref().jpeg_cameras.iter().flatten() {
                if !cameras.contains(&name.get_ref().as_str()) {
                    return Err(self.err(
                        name.span(),
                        format!("service[{i}].recorder.jpeg_cameras"),
                        format!(
                            "no camera `{}` in this station (cameras: {})",
                            name.get_ref(),
                            cameras.join(", ")
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// A sim and every `sim` camera read `[station] scene`; a hand in a scene without one is
    /// refused here rather than by a controller that never gets a state.
    fn scene_users(
        &self,
        raw: &RawFile,
        scene: Option<Scene>,
        services: &[ServiceSpec],
    ) -> Res<()> {
        for (i, svc) in services.iter().enumerate() {
            let needs_scene = svc.role == RoleKind::Sim
                || svc
                    .camera
                    .as_ref()
                    .is_some_and(|c| c.source == CameraSource::Sim);
            if needs_scene && scene.is_none() {
                let what = if svc.role == RoleKind::Sim {
                    "the sim"
                } else {
                    "a sim camera"
                };
                return Err(self.err(
                    raw.station.span(),
                    "station.scene",
                    format!(
                        "service `{}` is {what}: the station needs `scene = \"...\"` \
                         (arm | table | bread | bottles | battery)",
                        svc.name
                    ),
                ));
            }
            if let (Some(scene), Some(hand)) = (scene, &svc.hand)
                && hand.backend == HandBackendKind::Sim
                && !scene.has_hand()
            {
                let span = raw
                    .station
                    .get_ref()
                    .scene
                    .as_ref()
                    .map_or(raw.station.span(), |s| s.span());
                return Err(self.err(
                    span,
                    "station.scene",
                    format!(
                        "scene `{}` has no hand, but service[{i}] `{}` controls the sim's hand",
                        scene.name(),
                        svc.name
                    ),
                ));
            }
        }
        Ok(())
    }

    fn service(&self, i: usize, s: &RawService) -> Res<ServiceSpec> {
        let f = |k: &str| format!("service[{i}].{k}");
        let name = self.name(
            &s.name,
            &f("name"),
            |c| matches!(c, 'a'..='z' | '0'..='9' | '_'),
            "[a-z0-9_]",
            48,
        )?;
        let binary = self
            .binary(&s.binary)
            .map_err(|m| self.err(s.binary.span(), f("binary"), m))?;

        let env = match &s.env {
            Some(env) => {
                // setenv cannot take these; catch them here rather than at spawn time.
                let bad = env
                    .get_ref()
                    .iter()
                    .find(|(k, v)| k.is_empty() || k.contains(['=', '\0']) || v.contains('\0'));
                if let Some((k, _)) = bad {
                    return Err(self.err(
                        env.span(),
                        f("env"),
                        format!("`{k}` is not a valid environment variable"),
                    ));
                }
                env.get_ref().clone()
            }
            None => BTreeMap::new(),
        };
        let cpu_affinity = s
            .cpu_affinity
            .iter()
            .map(|c| self.int(c, &f("cpu_affinity"), 0, 1023).map(|c| c as usize))
            .collect::<Res<Vec<_>>>()?;
        let rt_priority = match &s.rt_priority {
            Some(p) => self.int(p, &f("rt_priority"), 0, 99)? as u8,
            None => 0,
        };
        let restart = match &s.restart {
            Some(r) => self.restart(i, r)?,
            None => RestartSpec::default(),
        };
        let camera = match &s.camera {
            Some(c) => Some(self.camera(i, c.get_ref())?),
            None => None,
        };
        let policy = match &s.policy {
            Some(p) => Some(self.policy(i, p.get_ref())?),
            None => None,
        };
        let depends_on = s.depends_on.as_ref().map_or_else(Vec::new, |d| {
            d.get_ref().iter().map(|n| n.get_ref().clone()).collect()
        });
        let role = self.role(i, s, &binary)?;
        let args = match &s.args {
            Some(a) if role != RoleKind::External && !a.get_ref().is_empty() => {
                return Err(self.err(
                    a.span(),
                    f("args"),
                    format!(
                        "a service of role `{}` takes its settings from its table \
                         ([service.{}]); args are only for role \"external\"",
                        role.name(),
                        role.name()
                    ),
                ));
            }
            Some(a) => a.get_ref().clone(),
            None => Vec::new(),
        };
        let sim = self.table(i, role, RoleKind::Sim, &s.sim, |r| self.sim(i, r.get_ref()))?;
        let arm = self.table(i, role, RoleKind::Arm, &s.arm, |r| {
            self.arm(i, r.get_ref(), r.span())
        })?;
        let hand = self.table(i, role, RoleKind::Hand, &s.hand, |r| {
            self.hand(i, r.get_ref(), r.span())
        })?;
        let executor = self.table(i, role, RoleKind::Executor, &s.executor, |r| {
            self.executor(i, r.get_ref())
        })?;
        let mut recorder = self.table(i, role, RoleKind::Recorder, &s.recorder, |r| {
            self.recorder(i, r.get_ref())
        })?;
        let viewer = self.table(i, role, RoleKind::Viewer, &s.viewer, |r| {
            self.viewer(i, r.get_ref())
        })?;
        let teleop = self.table(i, role, RoleKind::Teleop, &s.teleop, |r| {
            self.teleop(i, r.get_ref(), r.span())
        })?;
        // A recorder without a table records beside the station file.
        if let Some(r) = recorder.as_mut().filter(|r| r.dir.is_relative()) {
            r.dir = self.relative(&r.dir.to_string_lossy());
        }
        for (table, present, what) in [
            (RoleKind::Camera, camera.is_some(), "camera"),
            (RoleKind::Policy, policy.is_some(), "policy"),
        ] {
            if role == table && !present {
                return Err(self.err(
                    s.name.span(),
                    f(what),
                    format!("a service of role `{what}` needs a [service.{what}] table"),
                ));
            }
            if present && role != table && role != RoleKind::External {
                let span = if table == RoleKind::Camera {
                    s.camera.as_ref().map(|c| c.span())
                } else {
                    s.policy.as_ref().map(|c| c.span())
                };
                return Err(self.err(
                    span.unwrap_or(s.name.span()),
                    f(what),
                    format!(
                        "[service.{what}] is the table of role `{what}`; this service's role is `{}`",
                        role.name()
                    ),
                ));
            }
        }

        Ok(ServiceSpec {
            name,
            role,
            binary,
            args,
            env,
            depends_on,
            critical: s.critical,
            cpu_affinity,
            rt_priority,
            restart,
            camera,
            policy,
            sim,
            arm,
            hand,
            executor,
            recorder,
            viewer,
            teleop,
        })
    }

    /// `role = "..."`, else the binary's name when it names a role, else the role whose table
    /// the service has, else `external`.
    fn role(&self, i: usize, s: &RawService, binary: &Path) -> Res<RoleKind> {
        if let Some(r) = &s.role {
            return RoleKind::parse(r.get_ref()).ok_or_else(|| {
                let known: Vec<&str> = RoleKind::SERVICE_ROLES.iter().map(|r| r.name()).collect();
                self.err(
                    r.span(),
                    format!("service[{i}].role"),
                    format!(
                        "unknown role `{}` (one of {})",
                        r.get_ref(),
                        known.join(", ")
                    ),
                )
            });
        }
        // A binary named after a role has that role; a wrong table on it is then an error.
        let stem = binary.file_stem().and_then(|n| n.to_str()).unwrap_or("");
        if let Some(role) = RoleKind::parse(stem).filter(|r| *r != RoleKind::External) {
            return Ok(role);
        }
        let by_table = [
            (s.camera.is_some(), RoleKind::Camera),
            (s.policy.is_some(), RoleKind::Policy),
            (s.sim.is_some(), RoleKind::Sim),
            (s.arm.is_some(), RoleKind::Arm),
            (s.hand.is_some(), RoleKind::Hand),
            (s.executor.is_some(), RoleKind::Executor),
            (s.recorder.is_some(), RoleKind::Recorder),
            (s.viewer.is_some(), RoleKind::Viewer),
            (s.teleop.is_some(), RoleKind::Teleop),
        ];
        let tables: Vec<RoleKind> = by_table.iter().filter(|t| t.0).map(|t| t.1).collect();
        if let [first, second, ..] = tables[..] {
            return Err(self.err(
                s.name.span(),
                format!("service[{i}]"),
                format!(
                    "has both [service.{}] and [service.{}]: one role a service",
                    first.name(),
                    second.name()
                ),
            ));
        }
        if let Some(&role) = tables.first() {
            return Ok(role);
        }
        Ok(RoleKind::External)
    }

    /// The role table `table` of a service: parsed when written, defaults when the service has
    /// that role without one, an error when it belongs to another role.
    fn table<R, T: Default>(
        &self,
        i: usize,
        role: RoleKind,
        table: RoleKind,
        raw: &Option<Spanned<R>>,
        parse: impl FnOnce(&Spanned<R>) -> Res<T>,
    ) -> Res<Option<T>> {
        match raw {
            Some(r) if role == table || role == RoleKind::External => parse(r).map(Some),
            Some(r) => Err(self.err(
                r.span(),
                format!("service[{i}].{}", table.name()),
                format!(
                    "[service.{}] is the table of role `{}`; this service's role is `{}`",
                    table.name(),
                    table.name(),
                    role.name()
                ),
            )),
            None if role == table => Ok(Some(T::default())),
            None => Ok(None),
        }
    }

    /// A staged failure by its label (`no_grasp`); the error lists the labels.
    fn staged_failure(
        &self,
        v: &Spanned<String>,
        field: String,
    ) -> Res<station_msgs::StagedFailure> {
        station_msgs::StagedFailure::from_label(v.get_ref()).ok_or_else(|| {
            let all = station_msgs::StagedFailure::ALL;
            let names: Vec<&str> = all.iter().map(|k| k.label()).collect();
            self.err(
                v.span(),
                field,
                format!(
                    "{:?} is not a staged failure: one of {}",
                    v.get_ref(),
                    names.join(", ")
                ),
            )
        })
    }

    fn sim(&self, i: usize, r: &raw::RawSim) -> Res<SimSpec> {
        let f = |k: &str| format!("service[{i}].sim.{k}");
        let d = SimSpec::default();
        let lockstep_hand = match &r.lockstep_hand {
            Some(h) if *h.get_ref() && !r.lockstep => {
                return Err(self.err(h.span(), f("lockstep_hand"), "needs `lockstep = true`"));
            }
            Some(h) => *h.get_ref(),
            None => false,
        };
        Ok(SimSpec {
            seed: match &r.seed {
                Some(v) => self.int(v, &f("seed"), 0, i64::MAX)? as u64,
                None => d.seed,
            },
            lockstep: r.lockstep,
            lockstep_hand,
            lockstep_timeout: self.millis(
                &r.lockstep_timeout_ms,
                &f("lockstep_timeout_ms"),
                100,
            )?,
            max_steps: match &r.max_steps {
                Some(v) => Some(self.int(v, &f("max_steps"), 1, i64::MAX)? as u64),
                None => None,
            },
            stage: match &r.stage {
                Some(v) => self.staged_failure(v, f("stage"))?,
                None => d.stage,
            },
        })
    }

    fn arm(&self, i: usize, r: &raw::RawArm, table: Range<usize>) -> Res<ArmSpec> {
        let f = |k: &str| format!("service[{i}].arm.{k}");
        let d = ArmSpec::default();
        let backend = r.backend.unwrap_or(d.backend);
        let robot_ip = match (&r.robot_ip, backend) {
            (Some(ip), ArmBackendKind::Franka) => {
                Some(ip.get_ref().parse::<IpAddr>().map_err(|e| {
                    self.err(ip.span(), f("robot_ip"), format!("`{}`: {e}", ip.get_ref()))
                })?)
            }
            (Some(ip), ArmBackendKind::Sim) => {
                return Err(self.err(
                    ip.span(),
                    f("robot_ip"),
                    "only a \"franka\" arm has a robot_ip",
                ));
            }
            (None, ArmBackendKind::Franka) => {
                return Err(self.err(
                    table,
                    f("robot_ip"),
                    "backend \"franka\" needs `robot_ip = \"172.16.0.2\"` (the robot's FCI address)",
                ));
            }
            (None, ArmBackendKind::Sim) => None,
        };
        // A gain may be anything the controller accepts; a limit only at most the controller's.
        let gain = |v: &Option<Spanned<f64>>, k: &str, default: f64, max: f64, zero_ok: bool| {
            self.bounded(v, &f(k), default, max, zero_ok, "the controller's range")
        };
        let limit = |v: &Option<Spanned<f64>>, k: &str, max: f64| {
            self.bounded(
                v,
                &f(k),
                max,
                max,
                false,
                "the controller's own limit: a station file may only tighten it",
            )
        };
        let (g, gmax, l) = (d.gains, arm_control::ImpedanceGains::MAX, d.limits);
        Ok(ArmSpec {
            backend,
            robot_ip,
            franka: self.franka_session(i, r)?,
            load: match &r.load {
                Some(load) => self.load(i, load.get_ref(), load.span())?,
                None => d.load,
            },
            state_timeout: self.state_timeout(&r.state_timeout_ms, &f("state_timeout_ms"))?,
            first_state_timeout: self.millis(
                &r.first_state_timeout_ms,
                &f("first_state_timeout_ms"),
                d.first_state_timeout.as_millis() as u64,
            )?,
            gains: arm_control::ImpedanceGains {
                translational_stiffness: gain(
                    &r.stiffness_translation_n_per_m,
                    "stiffness_translation_n_per_m",
                    g.translational_stiffness,
                    gmax.translational_stiffness,
                    false,
                )?,
                translational_damping: gain(
                    &r.damping_translation_n_s_per_m,
                    "damping_translation_n_s_per_m",
                    g.translational_damping,
                    gmax.translational_damping,
                    false,
                )?,
                rotational_stiffness: gain(
                    &r.stiffness_rotation_nm_per_rad,
                    "stiffness_rotation_nm_per_rad",
                    g.rotational_stiffness,
                    gmax.rotational_stiffness,
                    false,
                )?,
                rotational_damping: gain(
                    &r.damping_rotation_nm_s_per_rad,
                    "damping_rotation_nm_s_per_rad",
                    g.rotational_damping,
                    gmax.rotational_damping,
                    false,
                )?,
                nullspace_stiffness: gain(
                    &r.stiffness_nullspace_nm_per_rad,
                    "stiffness_nullspace_nm_per_rad",
                    g.nullspace_stiffness,
                    gmax.nullspace_stiffness,
                    true,
                )?,
            },
            limits: ArmLimits {
                max_torque_step_nm: limit(
                    &r.max_torque_step_nm,
                    "max_torque_step_nm",
                    l.max_torque_step_nm,
                )?,
                position_error_clip_m: limit(
                    &r.position_error_clip_m,
                    "position_error_clip_m",
                    l.position_error_clip_m,
                )?,
                orientation_error_clip: limit(
                    &r.orientation_error_clip,
                    "orientation_error_clip",
                    l.orientation_error_clip,
                )?,
            },
        })
    }

    /// A finite number in (0, max] (or [0, max] with `zero_ok`); `default` when absent. `what`
    /// says where `max` comes from.
    fn bounded(
        &self,
        v: &Option<Spanned<f64>>,
        field: &str,
        default: f64,
        max: f64,
        zero_ok: bool,
        what: &str,
    ) -> Res<f64> {
        let Some(v) = v else { return Ok(default) };
        let x = *v.get_ref();
        let low_ok = if zero_ok { x >= 0.0 } else { x > 0.0 };
        if x.is_finite() && low_ok && x <= max {
            return Ok(x);
        }
        let low = if zero_ok { ">= 0" } else { "> 0" };
        Err(self.err(
            v.span(),
            field,
            format!("must be {low} and at most {max} ({what}), got {x}"),
        ))
    }

    fn hand(&self, i: usize, r: &raw::RawHand, table: Range<usize>) -> Res<HandSpec> {
        let f = |k: &str| format!("service[{i}].hand.{k}");
        let d = HandSpec::default();
        let backend = r.backend.unwrap_or(d.backend);
        Ok(HandSpec {
            backend,
            state_timeout: self.state_timeout(&r.state_timeout_ms, &f("state_timeout_ms"))?,
            first_state_timeout: self.millis(
                &r.first_state_timeout_ms,
                &f("first_state_timeout_ms"),
                d.first_state_timeout.as_millis() as u64,
            )?,
            tendon: match backend {
                HandBackendKind::Tendon => Some(self.tendon_bus(i, r, table)?),
                HandBackendKind::Sim => {
                    let given = [
                        ("port", r.port.as_ref().map(|v| v.span())),
                        ("baud_rate", r.baud_rate.as_ref().map(|v| v.span())),
                        ("rate_hz", r.rate_hz.as_ref().map(|v| v.span())),
                        ("hand_file", r.hand_file.as_ref().map(|v| v.span())),
                    ];
                    if let Some((k, Some(span))) = given.into_iter().find(|(_, s)| s.is_some()) {
                        return Err(self.err(span, f(k), "only a \"tendon\" hand has a servo bus"));
                    }
                    None
                }
            },
        })
    }

    /// `port`, `baud_rate`, `rate_hz`, `hand_file` of a `tendon` hand.
    fn tendon_bus(&self, i: usize, r: &raw::RawHand, table: Range<usize>) -> Res<TendonBusSpec> {
        let f = |k: &str| format!("service[{i}].hand.{k}");
        let needs = |k: &str, example: &str| {
            self.err(
                table.clone(),
                f(k),
                format!("backend \"tendon\" needs `{k} = {example}`"),
            )
        };
        let port = match &r.port {
            Some(p) if p.get_ref().is_empty() => {
                return Err(self.err(p.span(), f("port"), "must not be empty"));
            }
            Some(p) => PathBuf::from(p.get_ref()),
            None => {
                return Err(needs(
                    "port",
                    "\"/dev/ttyUSB0\" (the servo bus's serial device)",
                ));
            }
        };
        let hand_file = match &r.hand_file {
            Some(p) if p.get_ref().is_empty() => {
                return Err(self.err(p.span(), f("hand_file"), "must not be empty"));
            }
            Some(p) => self.relative(p.get_ref()),
            None => return Err(needs("hand_file", "\"hands/tendon_hand/tendon_hand.toml\"")),
        };
        let baud_rate = match &r.baud_rate {
            Some(v) => {
                let b = *v.get_ref();
                match TendonBusSpec::BAUD_RATES
                    .iter()
                    .find(|&&rate| i64::from(rate) == b)
                {
                    Some(&rate) => rate,
                    None => {
                        return Err(self.err(
                            v.span(),
                            f("baud_rate"),
                            format!(
                                "{b} is not a rate the servos take (one of {:?})",
                                TendonBusSpec::BAUD_RATES
                            ),
                        ));
                    }
                }
            }
            None => TendonBusSpec::DEFAULT_BAUD_RATE,
        };
        let rate_hz = match &r.rate_hz {
            Some(v) => self.int(v, &f("rate_hz"), 1, i64::from(TendonBusSpec::MAX_RATE_HZ))? as u32,
            None => TendonBusSpec::DEFAULT_RATE_HZ,
        };
        Ok(TendonBusSpec {
            port,
            baud_rate,
            rate_hz,
            hand_file,
        })
    }

    /// A controller's stale-state report must come before the hardware's own 20 ms reflex.
    fn state_timeout(&self, v: &Option<Spanned<i64>>, field: &str) -> Res<Duration> {
        Ok(Duration::from_millis(match v {
            Some(v) => self.int(v, field, 1, 19)? as u64,
            None => 5,
        }))
    }

    fn executor(&self, i: usize, r: &raw::RawExecutor) -> Res<ExecutorSpec> {
        let f = |k: &str| format!("service[{i}].executor.{k}");
        let d = ExecutorSpec::default();
        let positive = |v: &Option<Spanned<f64>>, field: &str, default: f64, max: f64| match v {
            Some(v) if !(v.get_ref().is_finite() && *v.get_ref() > 0.0 && *v.get_ref() <= max) => {
                Err(self.err(
                    v.span(),
                    field,
                    format!("must be > 0 and <= {max}, got {}", v.get_ref()),
                ))
            }
            Some(v) => Ok(*v.get_ref()),
            None => Ok(default),
        };
        Ok(ExecutorSpec {
            start_mode: r.start_mode.unwrap_or(d.start_mode),
            // Chunks hold 48 actions.
            request_after: match &r.request_after {
                Some(v) => self.int(v, &f("request_after"), 1, 48)? as usize,
                None => d.request_after,
            },
            blend: r.blend.unwrap_or(d.blend),
            blend_tau_actions: positive(&r.blend_tau_actions, &f("blend_tau_actions"), 5.0, 48.0)?,
            rate_hz: positive(&r.rate_hz, &f("rate_hz"), 15.0, 1000.0)?,
            starvation: self.millis(&r.starvation_ms, &f("starvation_ms"), 1000)?,
            teleop_timeout: self.millis(&r.teleop_timeout_ms, &f("teleop_timeout_ms"), 200)?,
        })
    }

    fn recorder(&self, i: usize, r: &raw::RawRecorder) -> Res<RecorderSpec> {
        let f = |k: &str| format!("service[{i}].recorder.{k}");
        let d = RecorderSpec::default();
        let text = |v: &Option<Spanned<String>>, k: &str, max: usize| match v {
            Some(t) if t.get_ref().len() > max => Err(self.err(
                t.span(),
                f(k),
                format!(
                    "at most {max} bytes (the episode event's field), got {}",
                    t.get_ref().len()
                ),
            )),
            Some(t) => Ok(t.get_ref().clone()),
            None => Ok(String::new()),
        };
        Ok(RecorderSpec {
            dir: match &r.dir {
                Some(p) if p.get_ref().is_empty() => {
                    return Err(self.err(p.span(), f("dir"), "must not be empty"));
                }
                Some(p) => PathBuf::from(p.get_ref()),
                None => d.dir,
            },
            compression: r.compression.unwrap_or(d.compression),
            flush: match &r.flush_ms {
                Some(v) => Duration::from_millis(self.int(v, &f("flush_ms"), 10, 1000)? as u64),
                None => d.flush,
            },
            min_free_bytes: match &r.min_free_mb {
                Some(v) => self.int(v, &f("min_free_mb"), 0, 1 << 30)? as u64 * 1024 * 1024,
                None => d.min_free_bytes,
            },
            task: text(&r.task, "task", 64)?,
            operator: text(&r.operator, "operator", 32)?,
            // Checked against the station's cameras once every service is read.
            jpeg_cameras: r
                .jpeg_cameras
                .iter()
                .flatten()
                .map(|c| c.get_ref().clone())
                .collect(),
            jpeg_quality: match &r.jpeg_quality {
                Some(v) => self.int(v, &f("jpeg_quality"), 1, 100)? as u8,
                None => d.jpeg_quality,
            },
        })
    }

    fn teleop(&self, i: usize, r: &raw::RawTeleop, table: Range<usize>) -> Res<TeleopSpec> {
        let f = |k: &str| format!("service[{i}].teleop.{k}");
        let d = TeleopSpec::default();
        let button =
            |v: &Option<Spanned<i64>>, key: &str, default: Option<u32>| -> Res<Option<u32>> {
                match v {
                    // -1: no button for this.
                    Some(b) if *b.get_ref() == -1 => Ok(None),
                    Some(b) => Ok(Some(self.int(b, &f(key), -1, 31)? as u32)),
                    None => Ok(default),
                }
            };
        let text = |v: &Option<Spanned<String>>, key: &str, max: usize| -> Res<String> {
            match v {
                Some(t) if t.get_ref().len() > max => Err(self.err(
                    t.span(),
                    f(key),
                    format!("longer than {max} bytes (an episode event's field)"),
                )),
                Some(t) => Ok(t.get_ref().clone()),
                None => Ok(String::new()),
            }
        };
        let max_linear_m_s = self.bounded(
            &r.max_linear_m_s,
            &f("max_linear_m_s"),
            d.max_linear_m_s,
            1.0,
            false,
            "a teleoperated end effector",
        )?;
        let max_angular_rad_s = self.bounded(
            &r.max_angular_rad_s,
            &f("max_angular_rad_s"),
            d.max_angular_rad_s,
            3.0,
            false,
            "a teleoperated end effector",
        )?;
        let wrist = r.wrist.unwrap_or(d.wrist);
        let fingers = r.fingers.unwrap_or(d.fingers);
        let spacemouse = match &r.spacemouse {
            Some(m) => self.spacemouse(i, m.get_ref(), max_linear_m_s, max_angular_rad_s)?,
            None => SpaceMouseSpec::default(),
        };
        let glove = match &r.glove {
            Some(g) => self.glove(i, g.get_ref())?,
            None => GloveSpec::default(),
        };
        let vision_pro = match &r.vision_pro {
            Some(v) => self.vision_pro(i, v.get_ref())?,
            None => VisionProSpec::default(),
        };
        let scripted = match &r.scripted {
            Some(s) => ScriptedSpec {
                file: s
                    .get_ref()
                    .file
                    .as_ref()
                    .map(|p| self.relative(p.get_ref())),
                looped: s.get_ref().looped.unwrap_or(false),
                clock: s.get_ref().clock.unwrap_or_default(),
            },
            None => ScriptedSpec::default(),
        };
        if (wrist == WristInput::Scripted || fingers == FingerInput::Scripted)
            && scripted.file.is_none()
        {
            return Err(self.err(
                table.clone(),
                f("scripted.file"),
                "a scripted wrist or fingers needs [service.teleop.scripted] file = \"...\"",
            ));
        }
        let retarget = r.retarget.as_ref().map(|p| self.relative(p.get_ref()));
        let hand_axes = match &r.hand_axes {
            Some(a) => self.axes(a, &f("hand_axes"), "MANO axes for the hand's x, y, z")?,
            None => d.hand_axes,
        };
        if matches!(fingers, FingerInput::Glove | FingerInput::VisionPro) && retarget.is_none() {
            return Err(self.err(
                table,
                f("retarget"),
                "keypoint fingers (glove, vision_pro) need `retarget = \"<retargeting config>.yml\"`",
            ));
        }
        if let Some(p) = &retarget
            && !p.is_file()
        {
            let span = r.retarget.as_ref().map(|s| s.span()).unwrap_or_default();
            return Err(self.err(
                span,
                f("retarget"),
                format!("{}: no such file", p.display()),
            ));
        }
        Ok(TeleopSpec {
            rate_hz: self
                .bounded(
                    &r.rate_hz,
                    &f("rate_hz"),
                    d.rate_hz,
                    500.0,
                    false,
                    "a command stream",
                )
                .and_then(|hz| match &r.rate_hz {
                    // The executor and the recorder expect an operator at 30 Hz or more.
                    Some(v) if hz < 30.0 => {
                        Err(self.err(v.span(), f("rate_hz"), format!("must be >= 30, got {hz}")))
                    }
                    _ => Ok(hz),
                })?,
            wrist,
            fingers,
            clutch: r.clutch.unwrap_or(d.clutch),
            clutch_button: button(&r.clutch_button, "clutch_button", d.clutch_button)?,
            episode_button: button(&r.episode_button, "episode_button", d.episode_button)?,
            success_button: button(&r.success_button, "success_button", None)?,
            failure_button: button(&r.failure_button, "failure_button", None)?,
            discard_button: button(&r.discard_button, "discard_button", None)?,
            task: text(&r.task, "task", 64)?,
            operator: text(&r.operator, "operator", 32)?,
            staged_failure: match &r.staged_failure {
                Some(v) => self.staged_failure(v, f("staged_failure"))?,
                None => d.staged_failure,
            },
            max_linear_m_s,
            max_angular_rad_s,
            input_timeout: self.millis(&r.input_timeout_ms, &f("input_timeout_ms"), 200)?,
            retarget,
            hand_axes,
            spacemouse,
            glove,
            vision_pro,
            scripted,
        })
    }

    /// Three axes `["-y", "x", "z"]`: for each target axis x, y, z the source axis along it and
    /// its sign; each source axis once.
    fn axes(&self, a: &Spanned<Vec<String>>, field: &str, what: &str) -> Res<[(usize, f64); 3]> {
        let parsed: Option<Vec<(usize, f64)>> = a
            .get_ref()
            .iter()
            .map(|s| {
                let (sign, axis) = match s.strip_prefix('-') {
                    Some(rest) => (-1.0, rest),
                    None => (1.0, s.strip_prefix('+').unwrap_or(s)),
                };
                ["x", "y", "z"]
                    .iter()
                    .position(|n| *n == axis)
                    .map(|k| (k, sign))
            })
            .collect();
        match parsed {
            Some(p) if p.len() == 3 && (0..3).all(|k| p.iter().any(|(a, _)| *a == k)) => {
                Ok([p[0], p[1], p[2]])
            }
            _ => Err(self.err(
                a.span(),
                field,
                format!(
                    "three {what}, each of x, y, z once with an optional sign (e.g. [\"-y\", \"x\", \"z\"])"
                ),
            )),
        }
    }

    fn spacemouse(
        &self,
        i: usize,
        r: &raw::RawSpaceMouse,
        max_linear_m_s: f64,
        max_angular_rad_s: f64,
    ) -> Res<SpaceMouseSpec> {
        let f = |k: &str| format!("service[{i}].teleop.spacemouse.{k}");
        let d = SpaceMouseSpec::default();
        let axes = match &r.axes {
            Some(a) => self.axes(a, &f("axes"), "device axes for base x, y, z")?,
            None => d.axes,
        };
        let deadband = match &r.deadband {
            Some(v) => self.int(v, &f("deadband"), 0, 1000)? as i32,
            None => d.deadband,
        };
        let full_scale = self.bounded(
            &r.full_scale,
            &f("full_scale"),
            d.full_scale,
            10_000.0,
            false,
            "raw units",
        )?;
        if full_scale <= deadband as f64 {
            let span = match (&r.full_scale, &r.deadband) {
                (Some(v), _) => v.span(),
                (None, Some(v)) => v.span(),
                (None, None) => 0..0,
            };
            return Err(self.err(
                span,
                f("full_scale"),
                format!("must be above the deadband ({deadband})"),
            ));
        }
        Ok(SpaceMouseSpec {
            socket: match &r.socket {
                Some(p) => self.relative(p.get_ref()),
                None => d.socket,
            },
            deadband,
            full_scale,
            linear_m_s: self.bounded(
                &r.linear_m_s,
                &f("linear_m_s"),
                d.linear_m_s.min(max_linear_m_s),
                max_linear_m_s,
                false,
                "the teleop's max_linear_m_s",
            )?,
            angular_rad_s: self.bounded(
                &r.angular_rad_s,
                &f("angular_rad_s"),
                d.angular_rad_s.min(max_angular_rad_s),
                max_angular_rad_s,
                false,
                "the teleop's max_angular_rad_s",
            )?,
            axes,
        })
    }

    fn glove(&self, i: usize, r: &raw::RawGlove) -> Res<GloveSpec> {
        let f = |k: &str| format!("service[{i}].teleop.glove.{k}");
        let d = GloveSpec::default();
        let listen = match &r.listen {
            Some(l) => {
                let s = l.get_ref();
                if let Some(addr) = s.strip_prefix("udp://") {
                    GloveListen::Udp(addr.parse().map_err(|e| {
                        self.err(
                            l.span(),
                            f("listen"),
                            format!("`{addr}`: {e} (want udp://HOST:PORT)"),
                        )
                    })?)
                } else if let Some(path) = s.strip_prefix("unix://") {
                    GloveListen::Unix(self.relative(path))
                } else {
                    return Err(self.err(
                        l.span(),
                        f("listen"),
                        format!("`{s}`: want udp://HOST:PORT or unix:///path"),
                    ));
                }
            }
            None => d.listen,
        };
        Ok(GloveSpec {
            listen,
            replay: r.replay.as_ref().map(|p| self.relative(p.get_ref())),
            replay_loop: r.replay_loop.unwrap_or(false),
        })
    }

    fn vision_pro(&self, i: usize, r: &raw::RawVisionPro) -> Res<VisionProSpec> {
        let f = |k: &str| format!("service[{i}].teleop.vision_pro.{k}");
        let d = VisionProSpec::default();
        Ok(VisionProSpec {
            host: match &r.host {
                Some(h) if h.get_ref().is_empty() => {
                    return Err(self.err(h.span(), f("host"), "empty"));
                }
                Some(h) => h.get_ref().clone(),
                None => d.host,
            },
            port: match &r.port {
                Some(p) => self.int(p, &f("port"), 1, 65535)? as u16,
                None => d.port,
            },
            side: r.side.unwrap_or(d.side),
            translation_scale: self.bounded(
                &r.translation_scale,
                &f("translation_scale"),
                1.0,
                10.0,
                false,
                "robot metres per operator metre",
            )?,
            yaw_deg: match &r.yaw_deg {
                Some(y) if !(y.get_ref().is_finite() && y.get_ref().abs() <= 360.0) => {
                    return Err(self.err(
                        y.span(),
                        f("yaw_deg"),
                        format!("must be within ±360, got {}", y.get_ref()),
                    ));
                }
                Some(y) => *y.get_ref(),
                None => d.yaw_deg,
            },
        })
    }

    fn viewer(&self, i: usize, r: &raw::RawViewer) -> Res<ViewerSpec> {
        let f = |k: &str| format!("service[{i}].viewer.{k}");
        let d = ViewerSpec::default();
        Ok(ViewerSpec {
            host: match &r.host {
                Some(h) => h.get_ref().parse::<IpAddr>().map_err(|e| {
                    self.err(h.span(), f("host"), format!("`{}`: {e}", h.get_ref()))
                })?,
                None => d.host,
            },
            port: match &r.port {
                Some(p) => self.int(p, &f("port"), 0, 65535)? as u16,
                None => d.port,
            },
            camera_rate_hz: self.bounded(
                &r.camera_rate_hz,
                &f("camera_rate_hz"),
                d.camera_rate_hz,
                60.0,
                false,
                "a live view",
            )?,
            state_rate_hz: self.bounded(
                &r.state_rate_hz,
                &f("state_rate_hz"),
                d.state_rate_hz,
                200.0,
                false,
                "a live view",
            )?,
        })
    }

    fn policy(&self, i: usize, p: &RawPolicy) -> Res<PolicySpec> {
        let f = |k: &str| format!("service[{i}].policy.{k}");
        let raw = &p.checkpoint;
        if raw.get_ref().is_empty() {
            return Err(self.err(raw.span(), f("checkpoint"), "must name a directory"));
        }
        let checkpoint = self.relative(raw.get_ref());
        if !checkpoint.is_dir() {
            let why = if checkpoint.exists() {
                "is not a directory"
            } else {
                "does not exist"
            };
            let msg = format!("checkpoint {} {why}", checkpoint.display());
            return Err(self.err(raw.span(), f("checkpoint"), msg));
        }
        let chunk_budget = self.millis(
            &p.chunk_budget_ms,
            &f("chunk_budget_ms"),
            DEFAULT_CHUNK_BUDGET_MS,
        )?;
        let ms = |v: &Option<Spanned<i64>>, k: &str, default: u64| self.millis(v, &f(k), default);
        Ok(PolicySpec {
            checkpoint,
            chunk_budget,
            device: p.device.unwrap_or(PolicyDevice::Cpu),
            dtype: p.dtype.unwrap_or(PolicyDtype::F32),
            pre_encode: p.pre_encode.unwrap_or(true),
            warmup: match &p.warmup {
                Some(v) => self.int(v, &f("warmup"), 0, 100)? as usize,
                None => 3,
            },
            noise_seed: match &p.noise_seed {
                Some(v) => self.int(v, &f("noise_seed"), 0, i64::MAX)? as u64,
                None => 0,
            },
            max_frame_age: ms(&p.max_frame_age_ms, "max_frame_age_ms", 500)?,
            fresh_frame: ms(&p.fresh_frame_ms, "fresh_frame_ms", 100)?,
        })
    }

    /// A bare name is looked up in the search dirs, then `$PATH`; a name with '/' is a path.
    fn binary(&self, b: &Spanned<String>) -> Result<PathBuf, String> {
        let name = b.get_ref();
        if name.is_empty() {
            return Err("must name an executable".into());
        }
        if name.contains('/') {
            let p = self.relative(name);
            return match executable(&p) {
                Ok(()) => Ok(p),
                Err(why) => Err(format!("{}: {why}", p.display())),
            };
        }
        let path_dirs = std::env::var_os("PATH")
            .map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
            .unwrap_or_default();
        // Like a shell, skip candidates that are not executable, but say so if nothing else is found.
        let mut skipped = String::new();
        for dir in self.binary_dirs.iter().chain(&path_dirs) {
            let p = dir.join(name);
            match executable(&p) {
                // Relative search dirs are taken from the current directory, like $PATH.
                Ok(()) => {
                    return std::path::absolute(&p).map_err(|e| format!("{}: {e}", p.display()));
                }
                Err(why) if skipped.is_empty() && why != "does not exist" => {
                    skipped = format!(" ({} {why})", p.display())
                }
                Err(_) => {}
            }
        }
        Err(format!(
            "`{name}` not found as an executable in {:?} or $PATH{skipped}",
            self.binary_dirs
        ))
    }

    fn restart(&self, i: usize, r: &Spanned<RawRestart>) -> Res<RestartSpec> {
        let f = |k: &str| format!("service[{i}].restart.{k}");
        let raw = r.get_ref();
        let d = RestartSpec::default();
        let policy = raw.policy.unwrap_or(d.policy);
        let backoff_initial =
            self.millis(&raw.backoff_initial_ms, &f("backoff_initial_ms"), 100)?;
        let backoff_max = self.millis(&raw.backoff_max_ms, &f("backoff_max_ms"), 5000)?;
        if backoff_max < backoff_initial {
            // Point at whichever of the two was written; the table itself otherwise.
            let span = raw
                .backoff_max_ms
                .as_ref()
                .or(raw.backoff_initial_ms.as_ref())
                .map_or(r.span(), |v| v.span());
            let msg = format!(
                "backoff_max_ms ({}) is less than backoff_initial_ms ({})",
                backoff_max.as_millis(),
                backoff_initial.as_millis()
            );
            return Err(self.err(span, f("backoff_max_ms"), msg));
        }
        // 0 would mean "never restart", which only `policy = "never"` may say.
        let min_restarts = if policy == RestartPolicy::Never { 0 } else { 1 };
        let max_restarts = match &raw.max_restarts {
            Some(m) => self.int(m, &f("max_restarts"), min_restarts, u32::MAX.into())? as u32,
            None => d.max_restarts,
        };
        Ok(RestartSpec {
            policy,
            backoff_initial,
            backoff_max,
            max_restarts,
        })
    }

    fn camera(&self, i: usize, c: &RawCamera) -> Res<CameraSpec> {
        let f = |k: &str| format!("service[{i}].camera.{k}");
        let name = self.name(
            &c.name,
            &f("name"),
            |c| matches!(c, 'a'..='z' | '0'..='9' | '_'),
            "[a-z0-9_]",
            32,
        )?;
        let width = self.int(&c.width, &f("width"), 1, 8192)? as u32;
        let height = self.int(&c.height, &f("height"), 1, 8192)? as u32;
        let rate_hz = *c.rate_hz.get_ref();
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 1000.0) {
            return Err(self.err(
                c.rate_hz.span(),
                f("rate_hz"),
                format!("must be > 0 and <= 1000, got {rate_hz}"),
            ));
        }
        let max_readers = match &c.max_readers {
            Some(m) => self.int(m, &f("max_readers"), 1, 16)? as usize,
            None => 4,
        };
        let device = match (c.source, &c.device) {
            (CameraSource::V4l2, Some(d)) if d.get_ref().starts_with("/dev/") => {
                Some(PathBuf::from(d.get_ref()))
            }
            (CameraSource::V4l2, Some(d)) => {
                return Err(self.err(
                    d.span(),
                    f("device"),
                    format!("must be a device node under /dev, got {:?}", d.get_ref()),
                ));
            }
            (CameraSource::V4l2, None) => {
                return Err(self.err(
                    c.name.span(),
                    f("device"),
                    "source \"v4l2\" needs `device = \"/dev/videoN\"`",
                ));
            }
            (_, Some(d)) => {
                return Err(self.err(d.span(), f("device"), "only a \"v4l2\" camera has a device"));
            }
            (_, None) => None,
        };
        Ok(CameraSpec {
            name,
            source: c.source,
            device,
            width,
            height,
            rate_hz,
            pixel_format: c.pixel_format,
            max_readers,
        })
    }

    /// Checks depends_on and orders services dependencies first, otherwise in file order.
    fn start_order(
        &self,
        raw: &[Spanned<RawService>],
        services: &[ServiceSpec],
    ) -> Res<Vec<usize>> {
        let mut deps: Vec<Vec<usize>> = Vec::with_capacity(services.len());
        for (i, s) in raw.iter().enumerate() {
            let mut mine = Vec::new();
            for d in s.get_ref().depends_on.iter().flat_map(|d| d.get_ref()) {
                let field = format!("service[{i}].depends_on");
                let name = d.get_ref();
                if *name == services[i].name {
                    return Err(self.err(
                        d.span(),
                        field,
                        format!("service `{name}` depends on itself"),
                    ));
                }
                match services.iter().position(|o| o.name == *name) {
                    Some(j) => mine.push(j),
                    None => {
                        return Err(self.err(d.span(), field, format!("unknown service `{name}`")));
                    }
                }
            }
            deps.push(mine);
        }

        // Repeatedly start the first service (in file order) whose dependencies have all started.
        let n = services.len();
        let mut started = vec![false; n];
        let mut order = Vec::with_capacity(n);
        while let Some(i) = (0..n).find(|&i| !started[i] && deps[i].iter().all(|&d| started[d])) {
            started[i] = true;
            order.push(i);
        }
        if order.len() == n {
            return Ok(order);
        }

        // Every service left waits on another one left, so walking from any of them loops.
        let mut walk = vec![(0..n).find(|&i| !started[i]).unwrap_or(0)];
        let cycle = loop {
            let cur = *walk.last().unwrap_or(&0);
            let next = deps[cur]
                .iter()
                .copied()
                .find(|&d| !started[d])
                .unwrap_or(cur);
            if let Some(pos) = walk.iter().position(|&w| w == next) {
                break walk.split_off(pos);
            }
            walk.push(next);
        };
        // Report at the cycle's first service in file order.
        let k = (0..cycle.len()).min_by_key(|&k| cycle[k]).unwrap_or(0);
        let mut names: Vec<&str> = cycle[k..]
            .iter()
            .chain(&cycle[..k])
            .map(|&c| services[c].name.as_str())
            .collect();
        names.push(names[0]);
        let first = cycle[k];
        let span = raw[first]
            .get_ref()
            .depends_on
            .as_ref()
            .map_or(raw[first].span(), |d| d.span());
        Err(self.err(
            span,
            format!("service[{first}].depends_on"),
            format!("dependency cycle: {}", names.join(" -> ")),
        ))
    }
}

/// Ok if `p` is a file with an execute bit.
fn executable(p: &Path) -> Result<(), &'static str> {
    let meta = std::fs::metadata(p).map_err(|_| "does not exist")?;
    if !meta.is_file() {
        return Err("is not a file");
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        if meta.permissions().mode() & 0o111 == 0 {
            return Err("is not executable");
        }
    }
    Ok(())
}
