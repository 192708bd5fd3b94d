//! The real `sim` binary under a private station file: it reports ready, publishes 1 kHz
//! hardware states, follows torque commands, brakes when they stop, rejects unknown arguments and
//! stops cleanly on SIGTERM.

use station_ipc::Ipc;
use station_ipc::resources::ScratchDomain;
use station_msgs::{ArmTorqueCommand, ControlMode, sim_arm_command, sim_arm_state, sim_hand_state};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A station of the sim alone in `scene`, with `sim_table` as its `[service.sim]` table.
fn station_file(domain: &ScratchDomain, scene: &str, sim_table: &str) -> PathBuf {
    let s = &domain.settings;
    std::fs::create_dir_all(&s.root).unwrap();
    let path = s.root.join("station.toml");
    std::fs::write(
        &path,
        format!(
            "[station]\nname = \"simproc\"\niceoryx2_config = {:?}\nipc_prefix = {:?}\nipc_root = {:?}\n\
             scene = {scene:?}\n\n\
             [[service]]\nname = \"sim\"\nbinary = {:?}\n[service.sim]\n{sim_table}",
            s.config_file.canonicalize().unwrap(),
            s.prefix,
            s.root,
            env!("CARGO_BIN_EXE_sim"),
        ),
    )
    .unwrap();
    path
}

/// Starts the binary as the orchestrator does: `--station <file> --service <name>`.
fn spawn(station: &PathBuf) -> Child {
    Command::new(env!("CARGO_BIN_EXE_sim"))
        .arg("--station")
        .arg(station)
        .args(["--service", "sim"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Kills the child if the test fails before it ends.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

#[test]
fn the_sim_process_behaves_like_hardware() {
    let domain = ScratchDomain::new("simproc");
    let station = station_file(&domain, "table", "seed = 3\n");
    let ipc = Ipc::new("test_controller", &domain.settings).unwrap();
    let state = ipc.subscriber(&sim_arm_state()).unwrap();
    let hand = ipc.subscriber(&sim_hand_state()).unwrap();
    let cmd = ipc.publisher(&sim_arm_command()).unwrap();
    let mut child = Guard(spawn(&station));

    // Follow the states for 0.5 s, answering each with a zero-torque command.
    let start = Instant::now();
    let (mut seq, mut last) = (0, None);
    let (mut first_tracking, mut first_state_seq) = (None, None);
    // Generous: on a loaded test machine the sim's process may take a while to start.
    while start.elapsed() < Duration::from_secs(10) {
        let mut newest = None;
        while let Some(s) = state.receive().unwrap() {
            newest = Some(*s.payload());
            first_state_seq.get_or_insert(s.payload().seq);
        }
        if let Some(s) = newest {
            if s.mode == ControlMode::Tracking as u32 && first_tracking.is_none() {
                first_tracking = Some(Instant::now());
            }
            if first_tracking.is_some_and(|t| t.elapsed() > Duration::from_millis(500)) {
                last = Some(s);
                break;
            }
            seq += 1;
            cmd.send(&ArmTorqueCommand {
                seq,
                stamp_ns: 0,
                state_seq: s.seq,
                tau_nm: [0.0; 7],
            })
            .unwrap();
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    let last = last.expect("the sim published states and tracked our commands");
    // The sim's own count of the states it published (this thread may be starved and miss some):
    // a paced sim publishes 1 kHz, so well over 300 in the half second of tracking.
    let published = last.seq - first_state_seq.unwrap_or(last.seq);
    assert!(published > 300, "only {published} states in ~0.5 s");
    assert_eq!(last.mode, ControlMode::Tracking as u32);
    assert!(last.applied_command_seq > 0);
    assert!(
        hand.receive().unwrap().is_some(),
        "hand states are published too"
    );

    // Silence: within 20 ms of sim time (plus scheduling slack) the arm reports Braked.
    std::thread::sleep(Duration::from_millis(100));
    let mut newest = None;
    while let Some(s) = state.receive().unwrap() {
        newest = Some(*s.payload());
    }
    assert_eq!(
        newest.expect("states keep coming").mode,
        ControlMode::Braked as u32
    );

    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.0.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let status = child.0.wait().unwrap();
    assert!(status.success(), "sim exited with {status}");
}

#[test]
fn an_unknown_field_of_its_table_is_refused_by_name() {
    let domain = ScratchDomain::new("simprocargs");
    let station = station_file(&domain, "bread", "sped = 3\n");
    let mut child = Guard(spawn(&station));
    let start = Instant::now();
    while child.0.try_wait().unwrap().is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "sim did not exit on a bad field"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = std::mem::replace(&mut child.0, Command::new("true").spawn().unwrap())
        .wait_with_output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("service[0].sim.sped") && err.contains("unknown field `sped`"),
        "{err}"
    );
}
