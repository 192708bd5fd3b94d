//! Test stations: a station file in a temporary directory with its own iceoryx2 prefix and root,
//! so tests run in parallel without seeing each other, and the real `orchestrator up` on it.

use station_config::Station;
use station_ipc::iceoryx2::config::Config;
use station_ipc::{Ipc, IpcSettings};
use station_msgs::{OrchestratorStatus, SupervisedState};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A built binary of the workspace, next to the test executable's `deps` directory.
pub fn bin(name: &str) -> PathBuf {
    // Tests run from target/<profile>/deps/; the binaries sit one level up.
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target profile directory");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: build the binaries first (cargo build --workspace --bins)",
        path.display()
    );
    path
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// One camera of a test station.
#[derive(Clone, Debug)]
pub struct TestCamera {
    pub name: &'static str,
    pub width: u32,
    pub height: u32,
    pub rate_hz: f64,
    pub pixel_format: &'static str,
    pub critical: bool,
    pub restart: &'static str,
}

impl TestCamera {
    pub fn new(name: &'static str, width: u32, height: u32, rate_hz: f64) -> Self {
        Self {
            name,
            width,
            height,
            rate_hz,
            pixel_format: "rgb8",
            critical: false,
            restart: "always",
        }
    }

    pub fn service(&self) -> String {
        format!("camera_{}", self.name)
    }
}

/// A station file in a fresh temporary directory.
pub struct TestStation {
    pub dir: PathBuf,
    pub file: PathBuf,
    pub prefix: String,
    pub root: PathBuf,
}

static COUNTER: AtomicUsize = AtomicUsize::new(0);

impl TestStation {
    pub fn new(cameras: &[TestCamera]) -> Self {
        Self::with_station_fields(cameras, "")
    }

    /// Like `new`, with extra lines for the `[station]` table (e.g. `heartbeat_timeout_ms = 400`).
    pub fn with_station_fields(cameras: &[TestCamera], station_fields: &str) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let tag = format!("{}_{n}", std::process::id());
        let dir = std::env::temp_dir().join(format!("station-test-{tag}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        let prefix = format!("iox2t{tag}_");
        let root = dir.join("ipc");
        let mut text = format!(
            "[station]\nname = \"test-station\"\niceoryx2_config = \"{}\"\nipc_prefix = \"{prefix}\"\nipc_root = \"{}\"\nstop_timeout_ms = 2000\n{station_fields}",
            repo_root().join("configs/iceoryx2.toml").display(),
            root.display()
        );
        for cam in cameras {
            text += &format!(
                "\n[[service]]\nname = \"{}\"\nbinary = \"camera\"\ncritical = {}\nrestart = {{ policy = \"{}\", backoff_initial_ms = 50, backoff_max_ms = 1000, max_restarts = 20 }}\n[service.camera]\nname = \"{}\"\nsource = \"synthetic\"\nwidth = {}\nheight = {}\nrate_hz = {}\npixel_format = \"{}\"\nmax_readers = 3\n",
                cam.service(),
                cam.critical,
                cam.restart,
                cam.name,
                cam.width,
                cam.height,
                cam.rate_hz,
                cam.pixel_format
            );
        }
        let file = dir.join("station.toml");
        std::fs::write(&file, text).expect("write station file");
        Self {
            dir,
            file,
            prefix,
            root,
        }
    }

    pub fn ipc_settings(&self) -> IpcSettings {
        IpcSettings {
            config_file: repo_root().join("configs/iceoryx2.toml"),
            prefix: self.prefix.clone(),
            root: self.root.clone(),
        }
    }

    pub fn config(&self) -> Config {
        station_ipc::load_config(&self.ipc_settings()).expect("iceoryx2 config")
    }

    /// A node for the test itself to read topics with.
    pub fn node(&self, name: &str) -> Ipc {
        Ipc::new(name, &self.ipc_settings()).expect("test node")
    }

    pub fn load(&self) -> Station {
        Station::load(
            &self.file,
            &[bin("orchestrator").parent().unwrap().to_path_buf()],
        )
        .expect("test station is valid")
    }

    /// Runs `orchestrator up` on this station; its output is kept for assertions.
    pub fn up(&self) -> Orchestrator {
        Orchestrator::start(&self.file)
    }

    pub fn shm_files(&self) -> Vec<PathBuf> {
        station_ipc::resources::shm_files(&self.prefix)
            .into_iter()
            .map(|(p, _)| p)
            .collect()
    }

    pub fn root_files(&self) -> Vec<PathBuf> {
        station_ipc::resources::root_files(&self.root, &self.prefix)
    }
}

impl Drop for TestStation {
    fn drop(&mut self) {
        // A failed test must not leave shared memory behind for the next run.
        for path in self.shm_files() {
            let _ = std::fs::remove_file(path);
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A running `orchestrator up`, stopped (SIGTERM) on drop.
pub struct Orchestrator {
    pub child: Child,
    pub output: Arc<Mutex<String>>,
}

impl Orchestrator {
    pub fn start(station_file: &Path) -> Self {
        Self::spawn(
            Command::new(bin("orchestrator"))
                .arg("up")
                .arg(station_file),
        )
    }

    /// `orchestrator --overlay <overlay> up <station_file>`: a station file run with the
    /// overlay's settings laid over it (the file itself is not touched).
    pub fn start_with_overlay(station_file: &Path, overlay: &Path) -> Self {
        Self::spawn(
            Command::new(bin("orchestrator"))
                .arg("--overlay")
                .arg(overlay)
                .arg("up")
                .arg(station_file),
        )
    }

    fn spawn(command: &mut Command) -> Self {
        let mut child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("orchestrator starts");
        let output = Arc::new(Mutex::new(String::new()));
        for stream in [
            child
                .stdout
                .take()
                .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
            child.stderr.take().map(|s| Box::new(s) as _),
        ]
        .into_iter()
        .flatten()
        {
            let output = output.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    eprintln!("{line}");
                    output.lock().unwrap().push_str(&(line + "\n"));
                }
            });
        }
        Self { child, output }
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn log(&self) -> String {
        self.output.lock().unwrap().clone()
    }

    /// Waits until the log contains `text`.
    pub fn wait_for_log(&self, text: &str, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if self.log().contains(text) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        false
    }

    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    pub fn terminate(&mut self) -> Option<ExitStatus> {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.pid()),
            nix::sys::signal::Signal::SIGTERM,
        );
        self.wait_exit(Duration::from_secs(20))
    }
}

impl Drop for Orchestrator {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() && self.terminate().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Polls the orchestrator's status until `pred` holds.
pub fn wait_status(
    ipc: &Ipc,
    timeout: Duration,
    pred: impl Fn(&OrchestratorStatus) -> bool,
) -> Option<OrchestratorStatus> {
    let sub = ipc
        .subscriber(&station_msgs::orchestrator_status())
        .expect("status subscriber");
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Ok(Some(s)) = sub.latest()
            && pred(&s)
        {
            return Some(*s);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

pub fn all_ready(status: &OrchestratorStatus) -> bool {
    status.service_count > 0
        && status
            .services()
            .iter()
            .all(|s| s.state == SupervisedState::Ready as u32)
}

pub fn service_pid(status: &OrchestratorStatus, service: &str) -> Option<u32> {
    status
        .services()
        .iter()
        .find(|s| s.name.as_str() == service)
        .map(|s| s.pid)
        .filter(|&p| p > 0)
}

/// A finished command's stdout and stderr, for assertion messages and error reports.
pub fn output_text(o: &std::process::Output) -> String {
    format!(
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Runs `station-cmd --station <station> ARGS` and asserts it succeeded.
pub fn station_cmd(station: &TestStation, args: &[&str]) -> std::process::Output {
    let out = Command::new(bin("station-cmd"))
        .arg("--station")
        .arg(&station.file)
        .args(args)
        .output()
        .expect("station-cmd runs");
    assert!(
        out.status.success(),
        "station-cmd {args:?}: {}",
        output_text(&out)
    );
    out
}

/// Appends the real policy on checkpoint `checkpoint` (relative to the station file) and the
/// stand-in executor in hold mode to a station of the three tiny-config cameras. The policy has
/// no robot to answer requests with: only its loading, warm-up and swap are under test, so its
/// ports are not checked ("external"); the executor plays nothing, so it takes a new instance on
/// receipt.
pub fn add_policy_and_holding_executor(station: &TestStation, checkpoint: &str) {
    let mut text = std::fs::read_to_string(&station.file).unwrap();
    text += &format!(
        "\n[[service]]\nname = \"policy\"\nbinary = \"policy\"\nrole = \"external\"\nenv = {{ RAYON_NUM_THREADS = \"1\" }}\n\
         depends_on = [\"camera_wrist_top\", \"camera_wrist_bottom\", \"camera_overhead\"]\n\
         restart = {{ policy = \"always\", backoff_initial_ms = 100, backoff_max_ms = 1000, max_restarts = 5 }}\n\
         [service.policy]\ncheckpoint = \"{checkpoint}\"\n\
         \n[[service]]\nname = \"executor\"\nbinary = \"test-executor\"\nargs = [\"--mode\", \"hold\"]\n"
    );
    std::fs::write(&station.file, text).unwrap();
}

/// Writes an untrained tiny policy checkpoint into `dir` with `policy-checkpoint init` (the
/// binary at `program`); the error is the tool's output.
pub fn init_tiny_checkpoint(program: &Path, dir: &Path, seed: u64) -> Result<(), String> {
    let out = Command::new(program)
        .args([
            "init",
            "--config",
            "tiny",
            "--seed",
            &seed.to_string(),
            "--out",
        ])
        .arg(dir)
        .output()
        .map_err(|e| format!("{}: {e}", program.display()))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("policy-checkpoint init: {}", output_text(&out)))
    }
}

/// The sim's deadline misses so far, from its heartbeat (`None` if none comes within 2 s).
pub fn sim_deadline_misses(ipc: &Ipc) -> Option<u64> {
    let sub = ipc.subscriber(&station_msgs::heartbeat("sim")).ok()?;
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        if let Ok(Some(b)) = sub.latest() {
            return Some(b.deadline_misses);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// The services of a lock-step simulated robot for a station file: the sim (scene from the
/// `[station]` table, `seed`), the arm and hand controllers on their sim backends.
pub fn lockstep_robot(seed: u64) -> String {
    let mut text = format!(
        "\n[[service]]\nname = \"sim\"\nbinary = \"sim\"\n\
         critical = true\nrestart = {{ policy = \"never\", max_restarts = 0 }}\n\
         [service.sim]\nseed = {seed}\nlockstep = true\nlockstep_timeout_ms = 100\n"
    );
    for name in ["arm", "hand"] {
        text += &format!(
            "\n[[service]]\nname = \"{name}\"\nbinary = \"{name}\"\ndepends_on = [\"sim\"]\n\
             restart = {{ policy = \"always\", backoff_initial_ms = 20, backoff_max_ms = 500, max_restarts = 5 }}\n\
             [service.{name}]\nbackend = \"sim\"\n"
        );
    }
    text
}

/// A right hand at `curl` (0 open .. 1 fist) as 21 MANO keypoints in dex-retargeting's frame:
/// the Vision Pro fake's synthetic hand through the client's own conversion.
pub fn mano_hand(curl: f64) -> [[f64; 3]; 21] {
    use vision_pro::fake::{synthetic_hand, update};
    let hand = synthetic_hand(nalgebra::Isometry3::translation(0.2, 1.0, -0.3), curl);
    let parsed = vision_pro::skeleton::parse_update(
        &update(Some(hand), None, None),
        vision_pro::Side::Right,
    )
    .expect("the synthetic hand is valid");
    let sample = vision_pro::HandSample {
        seq: 1,
        received_ns: 0,
        wrist_in_world: parsed.wrist_in_world,
        keypoints_in_wrist: parsed.keypoints_in_wrist,
        head_in_world: None,
    };
    vision_pro::keypoints_in_mano(&sample, vision_pro::Side::Right)
}

/// The last error `orchestrator status` shows for `service`, once it contains `text`.
pub fn wait_last_error(ipc: &Ipc, service: &str, text: &str, timeout: Duration) -> Option<String> {
    let error = |st: &OrchestratorStatus| {
        st.services()
            .iter()
            .find(|s| s.name.as_str() == service)
            .map(|s| s.last_error.as_str().to_string())
            .filter(|e| e.contains(text))
    };
    wait_status(ipc, timeout, |st| error(st).is_some()).and_then(|st| error(&st))
}
