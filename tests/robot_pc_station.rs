//! The robot-PC station file, `configs/station.franka.toml`, comes up whole against fakes: the
//! fake FCI robot on 127.0.0.1, the fake Dynamixel servo bus on a pseudo-terminal, synthetic
//! cameras in place of the V4L2 devices. The file is not edited: the test lays an overlay over
//! it (`orchestrator --overlay`), giving only what differs on a machine without the hardware.
//!
//! - every service comes up ready, the arm's FCI session sends the station file's collision
//!   thresholds and load, and the hand takes its servos over (torque on);
//! - a manual command (`station-cmd arm-nudge`) moves the fake robot;
//! - `kill -9` of the arm: the robot stops itself (its communication reflex, braked) and the
//!   orchestrator does what the file says: the arm is never restarted, and it is critical, so
//!   the whole station stops, cleanly, leaving no shared-memory file.

use franka_fci::fake_server::{FakeFciServer, FakeRobotConfig};
use franka_fci::wire::RobotMode;
use station_msgs::roles::Role;
use station_tests::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use tendon_hand::HandModel;
use tendon_hand::fake::{FakeBusConfig, FakeServoBus};

fn robot_pc_file() -> PathBuf {
    repo_root().join("configs/station.franka.toml")
}

fn build() {
    for b in [
        "orchestrator",
        "arm",
        "hand",
        "camera",
        "policy",
        "executor",
        "recorder",
        "teleop",
        "station-cmd",
    ] {
        let _ = bin(b);
    }
}

/// What differs from the robot PC: where the robot and the servo bus are, cameras that exist,
/// a recordings folder of the test's own, the test's shared-memory names. Everything else (the
/// controllers' settings, limits, restart policies, the hand file) is the station file's.
fn overlay(dir: &Path, station: &TestStation, fci_port: u16, servo_port: &Path) -> PathBuf {
    let mut text = format!(
        "# The robot-PC file against fakes on this machine.\n\
         [station]\nipc_prefix = \"{prefix}\"\nipc_root = \"{root}\"\n\
         # A test machine may refuse SCHED_FIFO; the robot PC requires it (the file says so).\n\
         rt_required = false\n\n\
         [[service]]\nname = \"arm\"\n[service.arm]\nbackend = \"franka\"\nrobot_ip = \"127.0.0.1\"\n\
         fci_port = {fci_port}\nerror_recovery = \"manual\"\n\n\
         [[service]]\nname = \"hand\"\n[service.hand]\nbackend = \"tendon\"\nport = \"{servo}\"\n\
         baud_rate = 3000000\nrate_hz = 200\nhand_file = \"{hand_file}\"\n\
         # The fake bus is a thread of this test on a pty: on a loaded machine its replies take\n\
         # longer than servos on a 3 Mbaud bus.\n\
         state_timeout_ms = 19\n\n\
         [[service]]\nname = \"recorder\"\n[service.recorder]\ndir = \"{recordings}\"\nmin_free_mb = 10\n",
        prefix = station.prefix,
        root = station.root.display(),
        servo = servo_port.display(),
        hand_file = hand_file().display(),
        recordings = dir.join("recordings").display(),
    );
    for (service, name) in [
        ("camera_wrist_top", "wrist_top"),
        ("camera_wrist_bottom", "wrist_bottom"),
        ("camera_overhead", "overhead"),
    ] {
        text += &format!(
            "\n[[service]]\nname = \"{service}\"\n[service.camera]\nname = \"{name}\"\n\
             source = \"synthetic\"\nwidth = 640\nheight = 480\nrate_hz = 30\npixel_format = \"rgb8\"\n\
             max_readers = 4\n"
        );
    }
    let path = dir.join("fakes.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn hand_file() -> PathBuf {
    repo_root().join("configs/hands/tendon_hand/tendon_hand.toml")
}

fn orchestrator(overlay: &Path, args: &[&str]) -> std::process::Output {
    Command::new(bin("orchestrator"))
        .arg("--overlay")
        .arg(overlay)
        .args(args)
        .arg(robot_pc_file())
        .output()
        .expect("orchestrator runs")
}

/// The fakes, the overlay pointing at them, and the running station.
struct RobotPc {
    fci: FakeFciServer,
    bus: FakeServoBus,
    station: TestStation,
    overlay: PathBuf,
    orch: Orchestrator,
    status: station_msgs::OrchestratorStatus,
}

impl RobotPc {
    fn up() -> RobotPc {
        let fci = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
        let model = HandModel::load(&hand_file()).unwrap();
        let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
        // A TestStation only for its shared-memory names and folder (and their cleanup).
        let station = TestStation::new(&[]);
        let overlay = overlay(&station.dir, &station, fci.tcp_port(), bus.port_path());
        let orch = Orchestrator::start_with_overlay(&robot_pc_file(), &overlay);
        let ipc = station.node("robot_pc_test");
        let status = wait_status(&ipc, Duration::from_secs(120), all_ready)
            .unwrap_or_else(|| panic!("not every service came up ready:\n{}", orch.log()));
        RobotPc {
            fci,
            bus,
            station,
            overlay,
            orch,
            status,
        }
    }

    fn assert_clean(&self) {
        assert_eq!(
            self.station.shm_files(),
            Vec::<PathBuf>::new(),
            "shared memory left behind"
        );
        assert_eq!(
            self.station.root_files(),
            Vec::<PathBuf>::new(),
            "iceoryx2 files left behind"
        );
        // The hand's servos were let go when the hand stopped.
        assert!(
            self.bus.servos().iter().all(|s| !s.torque_on()),
            "a servo still holds torque"
        );
    }
}

#[test]
fn the_robot_pc_station_comes_up_against_fakes_moves_and_goes_down_cleanly() {
    build();
    let mut pc = RobotPc::up();
    let names: Vec<String> = pc
        .status
        .services()
        .iter()
        .map(|s| s.name.as_str().to_string())
        .collect();
    for want in [
        "arm",
        "hand",
        "camera_wrist_top",
        "camera_wrist_bottom",
        "camera_overhead",
        "policy",
        "executor",
        "recorder",
        "teleop",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
    }
    let bins = [bin("orchestrator").parent().unwrap().to_path_buf()];
    let loaded =
        station_config::Station::load_with_overlay(&robot_pc_file(), Some(&pc.overlay), &bins)
            .unwrap();
    assert!(
        loaded.services.iter().all(|s| s.role != Role::Sim),
        "no sim on the robot PC"
    );

    // The FCI session set the file's collision thresholds and the hand's load.
    let log = pc.fci.log();
    let collision = log
        .collision_behavior
        .clone()
        .expect("SetCollisionBehavior was sent");
    assert_eq!(
        collision.upper_torque_thresholds_nominal[0], 20.0,
        "{collision:?}"
    );
    let load = log.load.clone().expect("SetLoad was sent");
    assert!((load.m_load - 0.705).abs() < 1e-9, "{load:?}");
    // The hand took every servo over.
    assert!(
        pc.bus.servos().iter().all(|s| s.torque_on()),
        "a servo without torque"
    );

    // A manual command moves the fake robot.
    let q0 = pc.fci.log().q;
    let out = Command::new(bin("station-cmd"))
        .arg("--station")
        .arg(robot_pc_file())
        .arg("--overlay")
        .arg(&pc.overlay)
        .args(["arm-nudge", "0.03", "0", "0", "--seconds", "3"])
        .output()
        .unwrap();
    assert!(out.status.success(), "station-cmd: {}", output_text(&out));
    let q1 = pc.fci.log().q;
    let moved: f64 = q0
        .iter()
        .zip(q1)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        moved > 0.01,
        "the fake robot's joints moved only {moved} rad"
    );

    let down = orchestrator(&pc.overlay, &["down"]);
    assert!(down.status.success(), "down: {}", output_text(&down));
    assert!(
        pc.orch.wait_exit(Duration::from_secs(30)).is_some(),
        "{}",
        pc.orch.log()
    );
    pc.assert_clean();
}

#[test]
fn a_killed_arm_brakes_the_robot_and_stops_the_station_as_configured() {
    build();
    let mut pc = RobotPc::up();
    // kill -9 of the arm: the robot's communication reflex stops it, and the orchestrator,
    // which never restarts the arm (restart "never") and loses the station with it (critical),
    // stops everything.
    let arm_pid = service_pid(&pc.status, "arm").expect("the arm's pid");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(arm_pid as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    while pc.fci.log().robot_mode != RobotMode::Reflex && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(
        pc.fci.log().robot_mode,
        RobotMode::Reflex,
        "the robot did not stop itself"
    );
    let exit = pc.orch.wait_exit(Duration::from_secs(30));
    let text = pc.orch.log();
    assert!(
        exit.is_some(),
        "the orchestrator kept the station up without its critical arm:\n{text}"
    );
    assert!(
        !text.contains("restarting arm in"),
        "the arm was restarted:\n{text}"
    );
    pc.assert_clean();
}
