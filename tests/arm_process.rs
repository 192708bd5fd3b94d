//! The arm controller as a process under the real orchestrator, on the real sim (paced, 1 kHz):
//! kill -9 the controller; the sim's reflex brakes and holds the arm, the orchestrator restarts
//! the controller, and the new one takes over from the held pose without a jump.

use arm_control::nalgebra::Vector3;
use arm_control::{PandaKinematics, Vector7};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_msgs::{ArmHardwareState, ArmTarget, ControlMode, Pose, monotonic_ns};
use station_tests::*;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

const START: Duration = Duration::from_secs(30);

fn arm_station() -> TestStation {
    let station = TestStation::new(&[]);
    let mut text = std::fs::read_to_string(&station.file).unwrap();
    text += "\n[[service]]\nname = \"sim\"\nbinary = \"sim\"\nargs = [\"--scene\", \"arm\", \"--seed\", \"5\"]\n\
             restart = { policy = \"always\", backoff_initial_ms = 50, backoff_max_ms = 1000, max_restarts = 5 }\n\
             \n[[service]]\nname = \"arm\"\nbinary = \"arm\"\nargs = [\"--backend\", \"sim\"]\ndepends_on = [\"sim\"]\n\
             restart = { policy = \"always\", backoff_initial_ms = 50, backoff_max_ms = 1000, max_restarts = 5 }\n";
    std::fs::write(&station.file, text).unwrap();
    station
}

fn flange(s: &ArmHardwareState) -> Vector3<f64> {
    PandaKinematics::default()
        .flange_in_base(&Vector7::from(s.q_rad))
        .translation
        .vector
}

#[test]
fn a_killed_arm_controller_is_braked_by_the_sim_restarted_and_takes_over_without_a_jump() {
    let _ = bin("sim");
    let _ = bin("arm");
    let station = arm_station();
    let orch = station.up();
    let ipc = station.node("arm_test");
    let states = ipc.subscriber(&station_msgs::sim_arm_state()).unwrap();
    let commands = ipc.subscriber(&station_msgs::sim_arm_command()).unwrap();
    let status = wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    let pid = service_pid(&status, "arm").unwrap();

    let drain = |newest: &mut Option<ArmHardwareState>,
                 mut each: Box<dyn FnMut(&ArmHardwareState) + '_>| {
        while let Some(s) = states.receive().unwrap() {
            each(s.payload());
            *newest = Some(*s.payload());
        }
    };

    // A 15 Hz target stream (CLOCK_MONOTONIC stamps) moves the arm 3 cm and holds it there,
    // before, through and after the kill: the new controller must take over from the braked pose
    // and pick the stream up again.
    let mut first = None;
    while first.is_none() {
        first = states.receive().unwrap().map(|s| *s.payload());
    }
    let start = PandaKinematics::default().flange_in_base(&Vector7::from(first.unwrap().q_rad));
    let goal = start.translation.vector + Vector3::new(0.0, 0.03, 0.0);
    let rot = start.rotation.quaternion();
    let target_pose = Pose {
        position_m: [goal.x, goal.y, goal.z],
        orientation_xyzw: [rot.i, rot.j, rot.k, rot.w],
    };
    let stop = Arc::new(AtomicBool::new(false));
    let publisher = {
        let (stop, settings) = (stop.clone(), station.ipc_settings());
        std::thread::spawn(move || {
            let ipc = station_ipc::Ipc::new("arm_test_targets", &settings).unwrap();
            let targets = ipc.publisher(&station_msgs::arm_target()).unwrap();
            let mut seq = 0;
            while !stop.load(Ordering::Relaxed) {
                seq += 1;
                let _ = targets.send(&ArmTarget {
                    seq,
                    stamp_ns: monotonic_ns(),
                    ee_target_in_base: target_pose,
                    ..Default::default()
                });
                std::thread::sleep(Duration::from_micros(66_667));
            }
        })
    };

    // The controller drives the arm (Tracking) there.
    let mut newest = None;
    let t = Instant::now();
    while t.elapsed() < Duration::from_millis(2500) {
        drain(&mut newest, Box::new(|_| {}));
        std::thread::sleep(Duration::from_millis(2));
    }
    let before = newest.expect("sim states");
    assert_eq!(
        before.mode,
        ControlMode::Tracking as u32,
        "the controller drives the arm:\n{}",
        orch.log()
    );
    let p_before = flange(&before);
    assert!(
        (p_before - goal).norm() < 0.002,
        "the arm reached the target: {p_before} vs {goal}"
    );
    while commands.receive().unwrap().is_some() {}

    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();
    let killed = Instant::now();

    // Braked, held, until the new controller's first command releases the brake.
    let (mut braked_states, mut braked_drift) = (0u64, 0.0f64);
    let mut takeover: Option<ArmHardwareState> = None;
    while takeover.is_none() {
        assert!(
            killed.elapsed() < Duration::from_secs(20),
            "no take-over:\n{}",
            orch.log()
        );
        let mut states_seen = Vec::new();
        drain(&mut newest, Box::new(|s| states_seen.push(*s)));
        for s in states_seen {
            if s.mode == ControlMode::Braked as u32 {
                braked_states += 1;
                braked_drift = braked_drift.max((flange(&s) - p_before).norm());
            } else if braked_states > 0 {
                takeover = Some(s);
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let takeover = takeover.unwrap();
    let takeover_after = killed.elapsed();
    let p_takeover = flange(&takeover);

    // The new controller's first 500 ms (sim time: 500 states).
    let mut first_commands = Vec::new();
    let (mut moved, mut last_seq) = (0.0f64, takeover.seq);
    let mut braked_again = false;
    let t = Instant::now();
    while last_seq < takeover.seq + 500 {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "states stopped:\n{}",
            orch.log()
        );
        let mut seen = Vec::new();
        drain(&mut newest, Box::new(|s| seen.push(*s)));
        for s in seen {
            if s.seq <= takeover.seq + 500 {
                moved = moved.max((flange(&s) - p_takeover).norm());
                braked_again |= s.mode == ControlMode::Braked as u32;
            }
            last_seq = s.seq;
        }
        while let Some(c) = commands.receive().unwrap() {
            first_commands.push(c.payload().tau_nm);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    stop.store(true, Ordering::Relaxed);
    publisher.join().unwrap();
    let first_max = |n: usize| {
        first_commands
            .iter()
            .take(n)
            .flatten()
            .fold(0.0f64, |m, t| m.max(t.abs()))
    };
    eprintln!(
        "kill -9: {braked_states} braked states, EE drift while braked {:.3} mm; take-over {:.0} ms after the kill; \
         first command max |tau| {:.3} Nm, first 10 {:.3} Nm, first 500 ms {:.3} Nm ({} commands seen); \
         EE moved {:.3} mm in the first 500 ms",
        braked_drift * 1e3,
        takeover_after.as_secs_f64() * 1e3,
        first_max(1),
        first_max(10),
        first_max(usize::MAX),
        first_commands.len(),
        moved * 1e3
    );
    assert!(
        braked_states >= 20,
        "the sim braked ({braked_states} braked states)"
    );
    assert!(
        braked_drift < 0.005,
        "EE drift while braked {braked_drift} m"
    );
    assert!(!braked_again, "the new controller kept the arm released");
    assert!(
        !first_commands.is_empty(),
        "commands from the new controller"
    );
    // The restarted controller ramps from zero at the 1 Nm/tick rate limit.
    assert!(
        first_max(1) <= 1.0 + 1e-9,
        "first command {:?}",
        first_commands[0]
    );
    assert!(first_max(10) <= 10.0 + 1e-9);
    assert!(
        first_max(usize::MAX) < 5.0,
        "torques in the first 500 ms up to {} Nm",
        first_max(usize::MAX)
    );
    assert!(
        moved < 0.005,
        "EE moved {moved} m in the first 500 ms after take-over"
    );

    let after = wait_status(&ipc, Duration::from_secs(10), |s| {
        all_ready(s) && service_pid(s, "arm").is_some_and(|p| p != pid)
    })
    .unwrap_or_else(|| panic!("arm not restarted:\n{}", orch.log()));
    let arm = after
        .services()
        .iter()
        .find(|s| s.name.as_str() == "arm")
        .unwrap();
    assert_eq!(arm.restarts, 1);
}
