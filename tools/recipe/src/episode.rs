//! One episode through the live simulated station, as a collector runs it: a station file for the
//! episode's seed, `orchestrator up`, the operator's stream through teleop's scripted source (its
//! episode button starts the recording and, at the end, stops it), the sim's judgement read when
//! the operator is done and given as the collector's label, the station taken down.
//!
//! The sim runs paced at 1 kHz by the wall clock, as the real robot does (a lock-step sim on an
//! idle machine runs several times faster, and each 15 Hz target then spans that much more
//! motion); the script plays on the sim's clock, so a loaded machine slows the operator with the
//! world instead of letting it run ahead.

use anyhow::{Context, bail};
use station_msgs::{
    EpisodeEvent, EpisodeEventKind, OrchestratorStatus, SimTaskOutcome, StagedFailure,
    SupervisedState, TaskFailure, TaskVerdict,
};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The station's iceoryx2 settings, written beside every episode's station file.
const ICEORYX2_TOML: &str = include_str!("../../../configs/iceoryx2.toml");
/// The cameras of the policy's input (DESIGN 1), rendered from the sim.
pub const CAMERAS: [&str; 3] = ["wrist_top", "wrist_bottom", "overhead"];
/// How long a station gets to come up (cameras compile the scene, the policy warms up).
const READY_TIMEOUT: Duration = Duration::from_secs(180);

/// Who drives the robot in an episode.
#[derive(Debug, Clone)]
pub enum Driver {
    /// An operator stream through teleop's scripted source.
    Script {
        script: PathBuf,
        /// The script's length in sim seconds (the episode ends then, if its end is not seen).
        script_s: f64,
    },
    /// The policy server: the station comes up with `start_checkpoint` live and the executor
    /// holding, `checkpoint` is hot-swapped in through the orchestrator, then the executor plays
    /// it for at most `seconds` of sim time (less once the task has succeeded and stays so).
    Policy {
        start_checkpoint: PathBuf,
        checkpoint: PathBuf,
        seconds: f64,
    },
}

/// A success that holds this long (sim s) ends a policy episode early.
const SUCCESS_HOLD_S: f64 = 2.0;

/// What one episode runs.
#[derive(Debug, Clone)]
pub struct EpisodeSpec {
    pub seed: u64,
    /// The sim's scene (the task's).
    pub scene: sim::Scene,
    pub driver: Driver,
    /// Record the episode (three sim cameras, the recorder into this folder).
    pub record_into: Option<PathBuf>,
    pub task: String,
    pub operator: String,
    /// The failure the sim stages at the start (a self-correction episode: the operator's
    /// button records it as one, with the failure); `None` for a demonstration or a rollout.
    pub stage: StagedFailure,
}

/// How the episode went.
#[derive(Debug, Clone)]
pub struct EpisodeResult {
    pub seed: u64,
    pub outcome: SimTaskOutcome,
    /// The recorder's episode (when recorded).
    pub recorded: Option<u32>,
    pub wall_s: f64,
    pub sim_s: f64,
}

impl EpisodeResult {
    pub fn success(&self) -> bool {
        self.outcome.verdict == TaskVerdict::Succeeded as u32
    }

    pub fn failure(&self) -> Option<&'static str> {
        (!self.success())
            .then(|| TaskFailure::from_code(self.outcome.failure).map_or("unknown", |f| f.label()))
    }
}

/// The IPC folder of an episode's station: short and in the temp folder, whatever `--out` is.
/// iceoryx2 names its event sockets after the folder, and a socket's path has at most 107
/// bytes: under an output folder 16 characters deeper than a test's, the controllers could not
/// open their listeners and the station never came up.
pub fn ipc_root(seed: u64) -> PathBuf {
    std::env::temp_dir().join(format!("recipe-{}-{seed}", std::process::id()))
}

/// The station file of one episode.
pub fn station_file(spec: &EpisodeSpec) -> String {
    let q = |p: &Path| format!("{:?}", p.display().to_string());
    let mut s = format!(
        "[station]\nname = \"recipe\"\niceoryx2_config = \"iceoryx2.toml\"\n\
         ipc_prefix = \"recipe_\"\nipc_root = {}\nrt_required = false\nscene = {:?}\n\
         ready_timeout_ms = 60000\n",
        q(&ipc_root(spec.seed)),
        spec.scene.name()
    );
    let service = |name: &str, binary: &str, depends: &[&str], restart: &str| {
        let deps: Vec<String> = depends.iter().map(|d| format!("{d:?}")).collect();
        format!(
            "\n[[service]]\nname = \"{name}\"\nbinary = \"{binary}\"\ndepends_on = [{}]\nrestart = {restart}\n",
            deps.join(", ")
        )
    };
    let again =
        "{ policy = \"always\", backoff_initial_ms = 20, backoff_max_ms = 500, max_restarts = 20 }";
    s += &service(
        "sim",
        "sim",
        &[],
        "{ policy = \"never\", max_restarts = 0 }",
    );
    s += &format!(
        "critical = true\n[service.sim]\nseed = {}\nlockstep = false\nstage = {:?}\n",
        spec.seed,
        spec.stage.label()
    );
    for name in ["arm", "hand"] {
        s += &service(name, name, &["sim"], again);
        s += &format!("[service.{name}]\nbackend = \"sim\"\n");
    }
    let mut teleop_deps = vec!["arm", "hand", "executor"];
    let camera_services: Vec<String> = CAMERAS.iter().map(|c| format!("camera_{c}")).collect();
    let policy = matches!(spec.driver, Driver::Policy { .. });
    if spec.record_into.is_some() || policy {
        for (camera, service_name) in CAMERAS.iter().zip(&camera_services) {
            s += &service(service_name, "camera", &["sim"], again);
            s += &format!(
                "[service.camera]\nname = \"{camera}\"\nsource = \"sim\"\nwidth = 224\nheight = 224\n\
                 rate_hz = 15\npixel_format = \"rgb8\"\nmax_readers = 4\n"
            );
        }
    }
    if let Some(dir) = &spec.record_into {
        s += &service("recorder", "recorder", &[], again);
        s += &format!(
            "[service.recorder]\ndir = {}\njpeg_cameras = [{}]\njpeg_quality = 90\n",
            q(dir),
            CAMERAS.map(|c| format!("{c:?}")).join(", ")
        );
        teleop_deps.push("recorder");
        teleop_deps.extend(camera_services.iter().map(String::as_str));
    }
    s += &service("executor", "executor", &["arm", "hand"], again);
    match &spec.driver {
        Driver::Script { script, .. } => {
            s += "[service.executor]\nstart_mode = \"teleop\"\n";
            // Last: the operator starts when the whole station is ready.
            s += &service("teleop", "teleop", &teleop_deps, again);
            s += &format!(
                "[service.teleop]\nwrist = \"scripted\"\nfingers = \"scripted\"\nclutch = \"always\"\n\
                 episode_button = 1\ntask = {:?}\noperator = {:?}\nstaged_failure = {:?}\n\
                 [service.teleop.scripted]\nfile = {}\nclock = \"sim\"\n",
                spec.task,
                spec.operator,
                spec.stage.label(),
                q(script)
            );
        }
        Driver::Policy {
            start_checkpoint, ..
        } => {
            // The robot holds until the checkpoint under test is live.
            s += "[service.executor]\nstart_mode = \"hold\"\n";
            let mut deps: Vec<&str> = camera_services.iter().map(String::as_str).collect();
            deps.extend(["arm", "hand"]);
            s += &service("policy", "policy", &deps, again);
            s += &format!(
                "env = {{ RAYON_NUM_THREADS = \"1\" }}\n[service.policy]\ncheckpoint = {}\n",
                q(start_checkpoint)
            );
        }
    }
    s
}

/// The teleop's episode button (bit 1 of `buttons`), pressed for this long at the start and at
/// the end of a script: several of teleop's polls even when the sim runs ahead of the wall.
pub const BUTTON_HOLD_S: f64 = 0.3;

/// Runs one episode; `work` is the episode's scratch folder (station file, IPC, logs).
pub fn run(spec: &EpisodeSpec, work: &Path) -> anyhow::Result<EpisodeResult> {
    std::fs::create_dir_all(work).with_context(|| format!("cannot create {}", work.display()))?;
    std::fs::write(work.join("iceoryx2.toml"), ICEORYX2_TOML)?;
    let file = work.join("station.toml");
    std::fs::write(&file, station_file(spec))?;
    let station = control_bench::load_station(&file)?;
    let orchestrator = std::env::current_exe()?
        .parent()
        .context("the tool's folder")?
        .join("orchestrator");
    let log = std::fs::File::create(work.join("orchestrator.log"))?;
    let child = Command::new(&orchestrator)
        .arg("up")
        .arg(&file)
        .stdout(Stdio::from(log.try_clone()?))
        .stderr(Stdio::from(log))
        .spawn()
        .with_context(|| format!("cannot start {}", orchestrator.display()))?;
    let mut up = Up(child);
    let started = Instant::now();
    let result = control_bench::with_node(&station, "recipe", |ipc| {
        let status = ipc.subscriber(&station_msgs::orchestrator_status())?;
        let world = ipc.subscriber(&station_msgs::sim_world_state())?;
        let outcomes = ipc.subscriber(&station_msgs::sim_task_outcome())?;
        let events = ipc.subscriber(&station_msgs::episode_event())?;
        let deadline = Instant::now() + READY_TIMEOUT;
        loop {
            if let Some(s) = status.latest()?
                && all_ready(&s)
            {
                break;
            }
            if let Some(exit) = up.0.try_wait()? {
                bail!(
                    "the station of seed {} stopped while starting ({exit}): see {}",
                    spec.seed,
                    work.join("orchestrator.log").display()
                );
            }
            if Instant::now() > deadline {
                bail!(
                    "the station of seed {} was not ready in {} s",
                    spec.seed,
                    READY_TIMEOUT.as_secs()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let tools = orchestrator.parent().context("the tool's folder")?;
        let (first_ms, outcome) = match &spec.driver {
            Driver::Script { script_s, .. } => watch_script(
                spec.seed, *script_s, &events, &world, &outcomes, &mut up, work,
            )?,
            Driver::Policy {
                checkpoint,
                seconds,
                ..
            } => {
                // The checkpoint under test, hot-swapped in through the orchestrator.
                let swap = Command::new(&orchestrator)
                    .args(["swap", "policy"])
                    .arg(checkpoint)
                    .arg("--station")
                    .arg(&file)
                    .output()
                    .with_context(|| format!("cannot run {} swap", orchestrator.display()))?;
                std::fs::write(
                    work.join("swap.log"),
                    [swap.stdout.as_slice(), swap.stderr.as_slice()].concat(),
                )?;
                if !swap.status.success() {
                    bail!(
                        "the swap to {} failed: {}",
                        checkpoint.display(),
                        String::from_utf8_lossy(&swap.stderr).trim()
                    );
                }
                if spec.record_into.is_some() {
                    let mut start = EpisodeEvent {
                        kind: EpisodeEventKind::Start as u32,
                        episode_kind: station_msgs::EpisodeKind::PolicyRollout as u32,
                        ..Default::default()
                    };
                    start.task.set(&spec.task);
                    start.operator.set(&spec.operator);
                    start.note.set(&format!("recipe eval seed {}", spec.seed));
                    control_bench::send_episode_event(ipc, start)?;
                }
                let mode = Command::new(tools.join("station-cmd"))
                    .arg("--station")
                    .arg(&file)
                    .args(["mode", "policy"])
                    .output()
                    .context("cannot run station-cmd")?;
                if !mode.status.success() {
                    bail!(
                        "station-cmd mode policy: {}",
                        String::from_utf8_lossy(&mode.stderr).trim()
                    );
                }
                let r = watch_policy(spec.seed, *seconds, &world, &outcomes, &mut up, work)?;
                if spec.record_into.is_some() {
                    let stop = EpisodeEvent {
                        kind: EpisodeEventKind::Stop as u32,
                        ..Default::default()
                    };
                    control_bench::send_episode_event(ipc, stop)?;
                }
                r
            }
        };
        let sim_s = outcome.seq.saturating_sub(first_ms) as f64 / 1e3;
        // The collector's label, from the sim's measurement.
        let mut recorded = None;
        if spec.record_into.is_some() {
            let success = outcome.verdict == TaskVerdict::Succeeded as u32;
            let mut label = EpisodeEvent {
                kind: if success {
                    EpisodeEventKind::Success
                } else {
                    EpisodeEventKind::Failure
                } as u32,
                ..Default::default()
            };
            let failure = TaskFailure::from_code(outcome.failure).map_or("unknown", |f| f.label());
            label
                .note
                .set(if success { "sim: succeeded" } else { failure });
            let s = control_bench::send_episode_event(ipc, label)?;
            recorded = Some(s.episode_index);
        }
        Ok(EpisodeResult {
            seed: spec.seed,
            outcome,
            recorded,
            wall_s: started.elapsed().as_secs_f64(),
            sim_s,
        })
    });
    up.down();
    // The orchestrator leaves no iceoryx2 file; the folder goes too.
    let _ = std::fs::remove_dir_all(ipc_root(spec.seed));
    result
}

type Sub<T> = station_ipc::Subscriber<T>;

/// Follows a scripted operator to its end: its two episode-button presses (with no recorder to
/// answer, both are starts), or its length and a margin. The first sim step seen and the sim's
/// judgement at the end.
fn watch_script(
    seed: u64,
    script_s: f64,
    events: &Sub<EpisodeEvent>,
    world: &Sub<station_msgs::SimWorldState>,
    outcomes: &Sub<SimTaskOutcome>,
    up: &mut Up,
    work: &Path,
) -> anyhow::Result<(u64, SimTaskOutcome)> {
    let mut presses = 0;
    let mut first_ms: Option<u64> = None;
    let mut last_ms = 0;
    let limit = Instant::now() + Duration::from_secs_f64(script_s * 10.0 + 60.0);
    loop {
        while let Some(e) = events.receive()? {
            if e.note.as_str() == "teleop button" || e.kind == EpisodeEventKind::Start as u32 {
                presses += 1;
            }
        }
        if let Some(w) = world.latest()? {
            first_ms.get_or_insert(w.seq);
            last_ms = w.seq;
        }
        let sim_s = first_ms.map_or(0.0, |f| (last_ms - f) as f64 / 1e3);
        if presses >= 2 || sim_s > script_s + 10.0 {
            break;
        }
        check_running(up, seed, work, sim_s, limit)?;
        std::thread::sleep(Duration::from_millis(20));
    }
    let outcome = *outcomes.latest()?.context("no sim/task/outcome/v1")?;
    Ok((first_ms.unwrap_or(0), outcome))
}

/// Lets the policy drive for `seconds` of sim time, or until its success has held
/// [`SUCCESS_HOLD_S`]; the first sim step seen and the sim's judgement at the end.
fn watch_policy(
    seed: u64,
    seconds: f64,
    world: &Sub<station_msgs::SimWorldState>,
    outcomes: &Sub<SimTaskOutcome>,
    up: &mut Up,
    work: &Path,
) -> anyhow::Result<(u64, SimTaskOutcome)> {
    let limit = Instant::now() + Duration::from_secs_f64(seconds * 10.0 + 60.0);
    let first_ms = loop {
        if let Some(w) = world.latest()? {
            break w.seq;
        }
        check_running(up, seed, work, 0.0, limit)?;
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut succeeded_since: Option<u64> = None;
    loop {
        let Some(o) = outcomes.latest()?.map(|o| *o) else {
            check_running(up, seed, work, 0.0, limit)?;
            std::thread::sleep(Duration::from_millis(20));
            continue;
        };
        let sim_s = o.seq.saturating_sub(first_ms) as f64 / 1e3;
        if o.verdict == TaskVerdict::Succeeded as u32 {
            let since = *succeeded_since.get_or_insert(o.seq);
            if (o.seq - since) as f64 / 1e3 >= SUCCESS_HOLD_S {
                return Ok((first_ms, o));
            }
        } else {
            succeeded_since = None;
        }
        if sim_s >= seconds {
            return Ok((first_ms, o));
        }
        check_running(up, seed, work, sim_s, limit)?;
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn check_running(
    up: &mut Up,
    seed: u64,
    work: &Path,
    sim_s: f64,
    limit: Instant,
) -> anyhow::Result<()> {
    if up.0.try_wait()?.is_some() {
        bail!(
            "the station of seed {seed} stopped during the episode: see {}",
            work.join("orchestrator.log").display()
        );
    }
    if Instant::now() > limit {
        bail!("the episode of seed {seed} did not end in time (sim at {sim_s:.1} s)");
    }
    Ok(())
}

fn all_ready(s: &OrchestratorStatus) -> bool {
    s.service_count > 0
        && s.services()
            .iter()
            .all(|r| r.state == SupervisedState::Ready as u32)
}

/// The running `orchestrator up`, taken down (SIGTERM, then SIGKILL) when dropped.
struct Up(Child);

impl Up {
    fn down(&mut self) {
        if self.0.try_wait().ok().flatten().is_some() {
            return;
        }
        let pid = nix::unistd::Pid::from_raw(self.0.id() as i32);
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if self.0.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        self.down();
    }
}
