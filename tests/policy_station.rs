//! The simulated station with the policy live, under the real orchestrator: the MuJoCo sim in
//! lock-step with the arm controller (every tick waits for its command, so a late controller is
//! counted as a missed tick), the hand controller, three synthetic cameras, the policy server on
//! the tiny untrained checkpoint and the executor.
//!
//! - three hot swaps to new checkpoints: zero missed arm ticks, the largest gap between arm
//!   setpoints at most 1.1 control periods, the executor plays each new instance;
//! - swaps to a corrupt and to a missing checkpoint are refused and the old policy stays live;
//! - kill -9 of the policy: the executor holds, the orchestrator restarts the policy, chunks
//!   flow again;
//! - a mode set by hand (`station-cmd mode hold`) survives a kill -9 of the executor: the
//!   executor remembers it itself.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_msgs::{ExecutorMode, ExecutorStatus};
use station_tests::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const START: Duration = Duration::from_secs(60);

/// `policy_backoff_ms`: how long the orchestrator waits before it restarts a dead policy.
fn policy_station(policy_backoff_ms: u64) -> TestStation {
    let station = TestStation::with_station_fields(&[], "scene = \"bread\"\n");
    let checkpoint = repo_root().join("configs/policies/tiny-untrained");
    let mut text = std::fs::read_to_string(&station.file).unwrap();
    text += "\n[[service]]\nname = \"sim\"\nbinary = \"sim\"\n\
             critical = true\nrestart = { policy = \"never\", max_restarts = 0 }\n\
             [service.sim]\nseed = 3\nlockstep = true\nlockstep_timeout_ms = 100\n";
    for (name, depends) in [("arm", "sim"), ("hand", "sim")] {
        text += &format!(
            "\n[[service]]\nname = \"{name}\"\nbinary = \"{name}\"\n\
             depends_on = [\"{depends}\"]\n\
             restart = {{ policy = \"always\", backoff_initial_ms = 20, backoff_max_ms = 500, max_restarts = 5 }}\n\
             [service.{name}]\nbackend = \"sim\"\n"
        );
    }
    for camera in ["wrist_top", "wrist_bottom", "overhead"] {
        text += &format!(
            "\n[[service]]\nname = \"camera_{camera}\"\nbinary = \"camera\"\n\
             restart = {{ policy = \"always\", backoff_initial_ms = 50, backoff_max_ms = 1000, max_restarts = 5 }}\n\
             [service.camera]\nname = \"{camera}\"\nsource = \"synthetic\"\nwidth = 96\nheight = 96\n\
             rate_hz = 15\npixel_format = \"rgb8\"\nmax_readers = 4\n"
        );
    }
    text += &format!(
        "\n[[service]]\nname = \"policy\"\nbinary = \"policy\"\nenv = {{ RAYON_NUM_THREADS = \"1\" }}\n\
         depends_on = [\"camera_wrist_top\", \"camera_wrist_bottom\", \"camera_overhead\", \"arm\", \"hand\"]\n\
         restart = {{ policy = \"always\", backoff_initial_ms = {policy_backoff_ms}, backoff_max_ms = 10000, max_restarts = 5 }}\n\
         [service.policy]\ncheckpoint = \"{}\"\n\
         \n[[service]]\nname = \"executor\"\nbinary = \"executor\"\n\
         depends_on = [\"arm\", \"hand\"]\n\
         restart = {{ policy = \"always\", backoff_initial_ms = 20, backoff_max_ms = 500, max_restarts = 5 }}\n\
         [service.executor]\nstart_mode = \"policy\"\n",
        checkpoint.display()
    );
    std::fs::write(&station.file, text).unwrap();
    station
}

fn swap(station: &TestStation, checkpoint: &Path, shadow: u32) -> Output {
    Command::new(bin("orchestrator"))
        .args(["swap", "policy"])
        .arg(checkpoint)
        .args(["--shadow", &shadow.to_string()])
        .arg("--station")
        .arg(&station.file)
        .output()
        .expect("orchestrator swap runs")
}

fn new_checkpoint(station: &TestStation, seed: u64) -> PathBuf {
    let dir = station.dir.join(format!("checkpoint-{seed}"));
    init_tiny_checkpoint(&bin("policy-checkpoint"), &dir, seed).unwrap_or_else(|e| panic!("{e}"));
    dir
}

/// Watches the executor's status from a thread of the test.
struct ExecutorWatch {
    latest: Arc<Mutex<ExecutorStatus>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ExecutorWatch {
    fn start(station: &TestStation) -> Self {
        let latest = Arc::new(Mutex::new(ExecutorStatus::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (latest, stop, settings) = (latest.clone(), stop.clone(), station.ipc_settings());
            std::thread::spawn(move || {
                let ipc = station_ipc::Ipc::new("policy_test_exec", &settings).unwrap();
                let sub = ipc.subscriber(&station_msgs::executor_status()).unwrap();
                while !stop.load(Ordering::Relaxed) {
                    if let Ok(Some(s)) = sub.latest() {
                        *latest.lock().unwrap() = *s.payload();
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            })
        };
        Self {
            latest,
            stop,
            thread: Some(thread),
        }
    }

    fn now(&self) -> ExecutorStatus {
        *self.latest.lock().unwrap()
    }

    fn wait(&self, timeout: Duration, what: &str, pred: impl Fn(&ExecutorStatus) -> bool) {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if pred(&self.now()) {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("executor never {what}: last status {:?}", self.now());
    }
}

impl Drop for ExecutorWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Reads every arm torque command the sim gets. A gap in the commands' own sequence means this
/// reader fell behind (not the controller's fault, skipped); with consecutive commands, the
/// difference of the states they answer is the gap between setpoints in control periods.
struct SetpointWatch {
    largest_gap: Arc<AtomicU64>,
    commands: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl SetpointWatch {
    fn start(station: &TestStation) -> Self {
        let largest_gap = Arc::new(AtomicU64::new(0));
        let commands = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (gap, count, stop, settings) = (
                largest_gap.clone(),
                commands.clone(),
                stop.clone(),
                station.ipc_settings(),
            );
            std::thread::spawn(move || {
                let ipc = station_ipc::Ipc::new("policy_test_setpoints", &settings).unwrap();
                let sub = ipc.subscriber(&station_msgs::sim_arm_command()).unwrap();
                let mut last: Option<(u64, u64)> = None;
                while !stop.load(Ordering::Relaxed) {
                    while let Ok(Some(c)) = sub.receive() {
                        let c = c.payload();
                        count.fetch_add(1, Ordering::Relaxed);
                        if let Some((seq, state_seq)) = last
                            && c.seq == seq + 1
                        {
                            gap.fetch_max(c.state_seq.saturating_sub(state_seq), Ordering::Relaxed);
                        }
                        last = Some((c.seq, c.state_seq));
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
            })
        };
        Self {
            largest_gap,
            commands,
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for SetpointWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn three_hot_swaps_keep_every_arm_tick_and_bad_checkpoints_are_refused() {
    for b in [
        "sim",
        "arm",
        "hand",
        "camera",
        "policy",
        "executor",
        "policy-checkpoint",
    ] {
        let _ = bin(b);
    }
    let station = policy_station(100);
    let orch = station.up();
    let ipc = station.node("policy_test");
    wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    let exec = ExecutorWatch::start(&station);
    let setpoints = SetpointWatch::start(&station);
    exec.wait(Duration::from_secs(30), "played instance 1", |s| {
        s.playing_policy_instance == 1 && s.actions_played > 20
    });
    let misses_before = sim_deadline_misses(&ipc).expect("sim heartbeat");

    for (i, seed) in [11u64, 12, 13].into_iter().enumerate() {
        let checkpoint = new_checkpoint(&station, seed);
        let shadow = if i == 0 { 2 } else { 0 };
        let out = swap(&station, &checkpoint, shadow);
        assert!(
            out.status.success(),
            "swap {i}: {}\n{}",
            output_text(&out),
            orch.log()
        );
        let instance = i as u64 + 2;
        exec.wait(Duration::from_secs(10), "played the new instance", |s| {
            s.live_policy_instance == instance && s.playing_policy_instance == instance
        });
        let played = exec.now().actions_played;
        exec.wait(Duration::from_secs(10), "kept playing", |s| {
            s.actions_played > played + 10 && s.playing_policy_instance == instance
        });
    }

    // A corrupt checkpoint (truncated weights) and a missing one: refused, instance 4 stays live.
    let corrupt = new_checkpoint(&station, 21);
    let weights = corrupt.join("model.safetensors");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let out = swap(&station, &corrupt, 0);
    assert!(
        !out.status.success(),
        "a corrupt checkpoint was taken: {}",
        output_text(&out)
    );
    assert!(
        output_text(&out).contains("model.safetensors"),
        "{}",
        output_text(&out)
    );
    let missing = station.dir.join("no-such-checkpoint");
    let out = swap(&station, &missing, 0);
    assert!(!out.status.success());
    assert!(
        output_text(&out).contains("no-such-checkpoint"),
        "{}",
        output_text(&out)
    );
    let played = exec.now().actions_played;
    exec.wait(Duration::from_secs(10), "kept playing instance 4", |s| {
        s.live_policy_instance == 4
            && s.playing_policy_instance == 4
            && s.actions_played > played + 10
    });

    let misses = sim_deadline_misses(&ipc).expect("sim heartbeat") - misses_before;
    let gap = setpoints.largest_gap.load(Ordering::Relaxed);
    let commands = setpoints.commands.load(Ordering::Relaxed);
    eprintln!(
        "swaps: {commands} arm commands seen, largest setpoint gap {gap} periods, {misses} missed ticks"
    );
    assert!(commands > 1000, "the arm commanded the sim: {commands}");
    assert_eq!(misses, 0, "missed arm ticks during the swaps");
    assert!(
        gap as f64 <= 1.1,
        "largest gap between arm setpoints: {gap} periods"
    );
}

#[test]
fn a_killed_policy_makes_the_executor_hold_until_the_restarted_one_answers() {
    for b in ["sim", "arm", "hand", "camera", "policy", "executor"] {
        let _ = bin(b);
    }
    // Restarted after 5 s: longer than the 3.2 s of actions a chunk holds, so the executor must
    // run out of actions and hold.
    let station = policy_station(5000);
    let orch = station.up();
    let ipc = station.node("policy_kill_test");
    let status = wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    let exec = ExecutorWatch::start(&station);
    exec.wait(Duration::from_secs(30), "played a chunk", |s| {
        s.actions_played > 20
    });
    let pid = service_pid(&status, "policy").unwrap();
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();

    // The playing chunk runs out (at most 48 actions, 3.2 s), then the executor holds.
    exec.wait(Duration::from_secs(5), "held", |s| s.starved == 1);
    let held = exec.now();
    assert!(held.starved_ticks > 0);
    // Restarted by the orchestrator; its chunks are played again.
    wait_status(&ipc, START, |st| {
        service_pid(st, "policy").is_some_and(|p| p != pid) && all_ready(st)
    })
    .unwrap_or_else(|| panic!("policy not restarted: {}", orch.log()));
    exec.wait(Duration::from_secs(30), "resumed", |s| {
        s.starved == 0
            && s.chunks_received > held.chunks_received
            && s.actions_played > held.actions_played + 10
    });
}

#[test]
fn a_mode_set_by_hand_survives_an_executor_restart() {
    for b in [
        "sim",
        "arm",
        "hand",
        "camera",
        "policy",
        "executor",
        "station-cmd",
    ] {
        let _ = bin(b);
    }
    let station = policy_station(200);
    let orch = station.up();
    let ipc = station.node("mode_memory_test");
    let status = wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    let exec = ExecutorWatch::start(&station);
    exec.wait(Duration::from_secs(30), "played a chunk", |s| {
        s.mode == ExecutorMode::Policy as u32 && s.actions_played > 5
    });
    let out = Command::new(bin("station-cmd"))
        .args(["--station"])
        .arg(&station.file)
        .args(["mode", "hold"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "station-cmd mode hold: {}",
        output_text(&out)
    );
    exec.wait(Duration::from_secs(5), "took hold", |s| {
        s.mode == ExecutorMode::Hold as u32
    });

    // The executor's own station-file mode is policy; the restarted one must learn hold.
    let before = exec.now();
    let pid = service_pid(&status, "executor").unwrap();
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();
    wait_status(&ipc, START, |st| {
        service_pid(st, "executor").is_some_and(|p| p != pid) && all_ready(st)
    })
    .unwrap_or_else(|| panic!("executor not restarted: {}", orch.log()));
    exec.wait(Duration::from_secs(10), "published as a new process", |s| {
        s.seq < before.seq
    });
    // The new executor starts in the mode it kept, and stays so.
    std::thread::sleep(Duration::from_secs(1));
    for _ in 0..10 {
        let s = exec.now();
        assert_eq!(
            s.mode,
            ExecutorMode::Hold as u32,
            "the restarted executor left hold: {s:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}
