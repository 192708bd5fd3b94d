//! The arm controller as a process under the real orchestrator, on the real sim (paced, 1 kHz):
//! kill -9 the controller, at rest or mid-motion; the sim's reflex brakes and holds the arm, the
//! orchestrator restarts the controller, and the new one takes over from the held pose without a
//! jump. And a controller that starts reports no missing sim state unless the sim fell silent.

use arm_control::nalgebra::Vector3;
use arm_control::{PandaKinematics, Vector7};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_msgs::{
    ArmHardwareState, ArmState, ArmTarget, ArmTorqueCommand, ControlMode, Heartbeat, Pose,
    ServiceState, monotonic_ns,
};
use station_tests::*;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

const START: Duration = Duration::from_secs(30);

fn arm_station() -> TestStation {
    arm_station_with_restart_backoff_ms(50)
}

/// The paced sim (arm scene) and the arm controller, restarted `backoff_ms` after it dies.
fn arm_station_with_restart_backoff_ms(backoff_ms: u64) -> TestStation {
    let station = TestStation::with_station_fields(&[], "scene = \"arm\"\n");
    let mut text = std::fs::read_to_string(&station.file).unwrap();
    text += &format!(
        "\n[[service]]\nname = \"sim\"\nbinary = \"sim\"\n\
         restart = {{ policy = \"always\", backoff_initial_ms = 50, backoff_max_ms = 1000, max_restarts = 5 }}\n\
         [service.sim]\nseed = 5\n\
         \n[[service]]\nname = \"arm\"\nbinary = \"arm\"\ndepends_on = [\"sim\"]\n\
         restart = {{ policy = \"always\", backoff_initial_ms = {backoff_ms}, backoff_max_ms = 1000, max_restarts = 5 }}\n\
         [service.arm]\nbackend = \"sim\"\n"
    );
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

/// A controller that starts on a running sim reports no "no state from the sim backend" unless
/// the sim really fell silent that long: the test watches the sim's states and measures the
/// largest gap between two of them once the controller's loop runs (a loaded machine may stall
/// the sim; then the report is right). This error showed after every
/// start-up: the controller's first tick is late behind the ports it opens, and the wake-up left
/// from the state that tick took ended the next tick's wait at once, with no new state.
#[test]
fn a_started_controller_reports_no_missing_state_while_the_sim_runs() {
    let _ = bin("sim");
    let _ = bin("arm");
    let station = arm_station();
    let ipc = station.node("arm_test");
    // Subscribed before anything starts, so the controller's first heartbeats are seen.
    let arm_beats = ipc.subscriber(&station_msgs::heartbeat("arm")).unwrap();
    let orch = station.up();
    let mut sim_gaps: Option<SimStateGaps> = None;
    let mut arm_beat: Option<Heartbeat> = None;
    let t = Instant::now();
    // When the controller reported ready (its loop starts then): wall clock and its stamp.
    let mut ready: Option<(Instant, u64)> = None;
    // Three heartbeats (10 Hz) of the running loop: its first ticks are the ones that erred.
    while ready.is_none_or(|(at, _)| at.elapsed() < Duration::from_millis(300)) {
        assert!(
            t.elapsed() < START,
            "the arm never got ready:\n{}",
            orch.log()
        );
        if let Some(b) = arm_beats.latest().unwrap() {
            if ready.is_none() && b.state == ServiceState::Active as u32 {
                ready = Some((Instant::now(), b.stamp_ns));
            }
            arm_beat = Some(*b);
        }
        if arm_beat.is_some() {
            sim_gaps
                .get_or_insert_with(|| SimStateGaps::open(&ipc))
                .poll();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let (arm_beat, gaps) = (arm_beat.unwrap(), sim_gaps.unwrap());
    let largest_gap_ns = gaps.largest_since(ready.unwrap().1);
    eprintln!(
        "after start-up: arm errors {} (last {:?}) in {} ticks; sim states since the arm got \
         ready: largest gap {:.2} ms, {} unseen stretches",
        arm_beat.errors,
        arm_beat.last_error.as_str(),
        arm_beat.iterations,
        largest_gap_ns as f64 * 1e-6,
        gaps.unseen
    );
    let sim_went_silent = largest_gap_ns >= ARM_STATE_TIMEOUT_NS || gaps.unseen > 0;
    assert!(
        arm_beat.errors == 0 || sim_went_silent,
        "the arm reports {:?} though no two sim states were {} ms apart:\n{}",
        arm_beat.last_error.as_str(),
        ARM_STATE_TIMEOUT_NS / 1_000_000,
        orch.log()
    );
}

/// The controller reports a missing state after this long without one (arm `STATE_TIMEOUT`).
const ARM_STATE_TIMEOUT_NS: u64 = 5_000_000;

/// The gaps between consecutive sim arm states, by their stamps (publish time, paced).
struct SimStateGaps {
    states: station_ipc::Subscriber<ArmHardwareState>,
    last: Option<(u64, u64)>,
    /// (stamp of the later state, gap before it).
    gaps_ns: Vec<(u64, u64)>,
    /// Stretches the test fell too far behind to see (their gaps are unknown).
    unseen: u64,
}

impl SimStateGaps {
    fn open(ipc: &station_ipc::Ipc) -> Self {
        Self {
            states: ipc.subscriber(&station_msgs::sim_arm_state()).unwrap(),
            last: None,
            gaps_ns: Vec::with_capacity(20_000),
            unseen: 0,
        }
    }

    fn poll(&mut self) {
        while let Some(s) = self.states.receive().unwrap() {
            if let Some((seq, stamp_ns)) = self.last {
                if s.seq == seq + 1 {
                    self.gaps_ns
                        .push((s.stamp_ns, s.stamp_ns.saturating_sub(stamp_ns)));
                } else {
                    self.unseen += 1;
                }
            }
            self.last = Some((s.seq, s.stamp_ns));
        }
    }

    /// The largest gap ending at or after `from_ns`.
    fn largest_since(&self, from_ns: u64) -> u64 {
        self.gaps_ns
            .iter()
            .filter(|(stamp, _)| *stamp >= from_ns)
            .map(|(_, gap)| *gap)
            .max()
            .unwrap_or(0)
    }
}

/// A 15 Hz target stream as the executor sends it (CLOCK_MONOTONIC stamps), from a thread and
/// node of its own, until stopped.
struct TargetStream {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl TargetStream {
    const PERIOD: Duration = Duration::from_micros(66_667);

    fn start(station: &TestStation, node: &'static str, pose: Pose) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (flag, settings) = (stop.clone(), station.ipc_settings());
        let thread = std::thread::spawn(move || {
            let ipc = station_ipc::Ipc::new(node, &settings).unwrap();
            let targets = ipc.publisher(&station_msgs::arm_target()).unwrap();
            let mut seq = 0;
            let mut next_send = Instant::now();
            while !flag.load(Ordering::Relaxed) {
                if Instant::now() >= next_send {
                    seq += 1;
                    let _ = targets.send(&ArmTarget {
                        seq,
                        stamp_ns: monotonic_ns(),
                        ee_target_in_base: pose,
                        ..Default::default()
                    });
                    next_send += Self::PERIOD;
                }
                // Short naps, so that `stop` returns within about a millisecond.
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Returns once the last target is sent: nothing newer follows.
    fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            thread.join().unwrap();
        }
    }
}

impl Drop for TargetStream {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Everything the sim and the controllers said, as the test saw it (a slow test thread may miss
/// samples: analyses go by sequence numbers, never by counts).
struct Recording {
    states_sub: station_ipc::Subscriber<ArmHardwareState>,
    commands_sub: station_ipc::Subscriber<ArmTorqueCommand>,
    arm_states_sub: station_ipc::Subscriber<ArmState>,
    states: Vec<ArmHardwareState>,
    commands: Vec<ArmTorqueCommand>,
    arm_states: Vec<ArmState>,
}

impl Recording {
    fn open(ipc: &station_ipc::Ipc) -> Self {
        Self {
            states_sub: ipc.subscriber(&station_msgs::sim_arm_state()).unwrap(),
            commands_sub: ipc.subscriber(&station_msgs::sim_arm_command()).unwrap(),
            arm_states_sub: ipc.subscriber(&station_msgs::arm_state()).unwrap(),
            states: Vec::with_capacity(20_000),
            commands: Vec::with_capacity(20_000),
            arm_states: Vec::with_capacity(20_000),
        }
    }

    fn poll(&mut self) {
        while let Some(s) = self.states_sub.receive().unwrap() {
            self.states.push(*s.payload());
        }
        while let Some(c) = self.commands_sub.receive().unwrap() {
            self.commands.push(*c.payload());
        }
        while let Some(a) = self.arm_states_sub.receive().unwrap() {
            self.arm_states.push(*a.payload());
        }
    }

    /// Polls until `done` holds; panics with `what` after `timeout`.
    fn poll_until(
        &mut self,
        timeout: Duration,
        what: &str,
        log: &dyn Fn() -> String,
        mut done: impl FnMut(&Self) -> bool,
    ) {
        let t = Instant::now();
        loop {
            self.poll();
            if done(self) {
                return;
            }
            assert!(t.elapsed() < timeout, "{what}:\n{}", log());
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn newest(&self) -> Option<&ArmHardwareState> {
        self.states.last()
    }

    fn state(&self, seq: u64) -> Option<&ArmHardwareState> {
        self.states.iter().rev().find(|s| s.seq <= seq)
    }
}

/// Steps of the sim per second (paced, 1 ms a step): sequence numbers are sim time.
const SIM_STEP_S: f64 = 1e-3;

/// Flange speed at state `seq`, from the flange positions `span` steps apart ending there.
fn flange_speed(rec: &Recording, seq: u64, span: u64) -> Option<f64> {
    let now = rec.state(seq)?;
    let before = rec.state(now.seq.checked_sub(span)?)?;
    let steps = now.seq - before.seq;
    (steps > 0).then(|| (flange(now) - flange(before)).norm() / (steps as f64 * SIM_STEP_S))
}

/// Polls until the flange moves at `speed` or `timeout` passes; returns the top speed seen.
fn wait_for_speed(rec: &mut Recording, speed: f64, timeout: Duration) -> f64 {
    let (t, mut top) = (Instant::now(), 0.0f64);
    while t.elapsed() < timeout && top < speed {
        rec.poll();
        if let Some(v) = rec.newest().and_then(|s| flange_speed(rec, s.seq, 5)) {
            top = top.max(v);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    top
}

fn pose_at(position: Vector3<f64>, like: &Pose) -> Pose {
    Pose {
        position_m: [position.x, position.y, position.z],
        orientation_xyzw: like.orientation_xyzw,
    }
}

fn flange_pose(s: &ArmHardwareState) -> Pose {
    let iso = PandaKinematics::default().flange_in_base(&Vector7::from(s.q_rad));
    let rot = iso.rotation.quaternion();
    Pose {
        position_m: [iso.translation.x, iso.translation.y, iso.translation.z],
        orientation_xyzw: [rot.i, rot.j, rot.k, rot.w],
    }
}

/// How far the target lies from the start: a few cm, so the arm is well under way when killed.
const MOVE_M: f64 = 0.05;
/// The controller is killed once the flange moves at least this fast.
const KILL_SPEED_M_S: f64 = 0.1;

#[test]
fn a_controller_killed_mid_motion_is_braked_restarted_and_holds_until_a_fresh_target() {
    let _ = bin("sim");
    let _ = bin("arm");
    // A restart 200 ms after the kill, twice the controller's 100 ms target watchdog: the last
    // target of the killed motion is stale for the new controller, whatever the machine's speed.
    let station = arm_station_with_restart_backoff_ms(200);
    let orch = station.up();
    let log = || orch.log();
    let ipc = station.node("arm_test");
    let mut rec = Recording::open(&ipc);
    let status = wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    let pid = service_pid(&status, "arm").unwrap();
    rec.poll_until(Duration::from_secs(5), "no sim state", &log, |r| {
        r.newest().is_some()
    });

    // Start moving toward a target MOVE_M away; kill -9 the controller at speed.
    let start = *rec.newest().unwrap();
    let start_pose = flange_pose(&start);
    let goal = flange(&start) + Vector3::new(0.0, MOVE_M, 0.0);
    let goal_pose = pose_at(goal, &start_pose);
    let stream = TargetStream::start(&station, "arm_test_targets", goal_pose);
    let top_speed = wait_for_speed(&mut rec, KILL_SPEED_M_S, Duration::from_secs(3));
    assert!(
        top_speed >= KILL_SPEED_M_S,
        "the arm never got up to {KILL_SPEED_M_S} m/s (top {top_speed:.3} m/s):\n{}",
        orch.log()
    );
    stream.stop();
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();
    let killed = Instant::now();

    // Braked, then taken over by the new controller (its first state not braked), then 500 ms.
    let braked_from = |r: &Recording| {
        r.states
            .iter()
            .find(|s| s.mode == ControlMode::Braked as u32 && s.seq > start.seq)
            .map(|s| s.seq)
    };
    rec.poll_until(Duration::from_secs(20), "no take-over", &log, |r| {
        braked_from(r).is_some_and(|b| {
            r.states
                .iter()
                .any(|s| s.seq > b && s.mode != ControlMode::Braked as u32)
        })
    });
    let takeover_after = killed.elapsed();
    let brake_seq = braked_from(&rec).unwrap();
    let takeover = *rec
        .states
        .iter()
        .find(|s| s.seq > brake_seq && s.mode != ControlMode::Braked as u32)
        .unwrap();
    rec.poll_until(Duration::from_secs(10), "states stopped", &log, |r| {
        r.newest().is_some_and(|s| s.seq >= takeover.seq + 500)
    });

    // Where commands stopped: the first state after the step that applied the killed
    // controller's last command (the sim's own watchdog counts from there).
    let at_kill = last_command_applied(&rec, brake_seq);
    let v_kill = flange_speed(&rec, at_kill.seq, 5).unwrap();
    let p_kill = flange(&at_kill);
    let braked: Vec<&ArmHardwareState> = rec
        .states
        .iter()
        .filter(|s| s.seq > at_kill.seq && s.seq < takeover.seq)
        .collect();
    let stop_distance = braked
        .iter()
        .map(|s| (flange(s) - p_kill).norm())
        .fold(0.0f64, f64::max);
    let last_braked = braked.last().unwrap();
    let rest_speed = flange_speed(&rec, last_braked.seq, 10).unwrap();
    let p_takeover = flange(&takeover);
    let after: Vec<&ArmHardwareState> = rec
        .states
        .iter()
        .filter(|s| s.seq >= takeover.seq && s.seq <= takeover.seq + 500)
        .collect();
    let drift = after
        .iter()
        .map(|s| (flange(s) - p_takeover).norm())
        .fold(0.0f64, f64::max);
    let braked_again = after.iter().any(|s| s.mode == ControlMode::Braked as u32);
    let new_commands: Vec<&ArmTorqueCommand> = rec
        .commands
        .iter()
        .filter(|c| c.state_seq >= brake_seq)
        .collect();
    // The new process numbers its commands from 1.
    let first_max = |n: u64| {
        new_commands
            .iter()
            .filter(|c| c.seq <= n)
            .flat_map(|c| c.tau_nm)
            .fold(0.0f64, |m, t| m.max(t.abs()))
    };
    let new_arm_modes: Vec<u32> = rec
        .arm_states
        .iter()
        .filter(|a| {
            a.stamp_ns >= takeover.stamp_ns && a.stamp_ns <= takeover.stamp_ns + 500_000_000
        })
        .map(|a| a.mode)
        .collect();
    eprintln!(
        "kill -9 mid-motion: top speed {:.3} m/s before the kill, {:.3} m/s at the last command (state {}); \
         braked {} steps after it; stop distance {:.2} mm; speed at the end of braking {:.2} mm/s; \
         take-over {:.0} ms after the kill ({} steps braked); first command max |tau| {:.3} Nm, \
         first 10 {:.3} Nm, first 500 ms {:.3} Nm ({} commands); drift in the first 500 ms {:.3} mm; \
         arm modes after take-over: {} hold, {} tracking",
        top_speed,
        v_kill,
        at_kill.seq,
        brake_seq - at_kill.seq,
        stop_distance * 1e3,
        rest_speed * 1e3,
        takeover_after.as_secs_f64() * 1e3,
        takeover.seq - brake_seq,
        first_max(1),
        first_max(10),
        first_max(u64::MAX),
        new_commands.len(),
        drift * 1e3,
        new_arm_modes
            .iter()
            .filter(|&&m| m == ControlMode::Hold as u32)
            .count(),
        new_arm_modes
            .iter()
            .filter(|&&m| m == ControlMode::Tracking as u32)
            .count(),
    );

    // The sim's reflex: braked BRAKE_AFTER_STEPS after the last command it applied.
    let coast_steps = brake_seq - at_kill.seq;
    assert!(
        coast_steps <= BRAKE_AFTER_STEPS + 1,
        "braked {coast_steps} steps after the last command"
    );
    let v_brake = flange_speed(&rec, brake_seq, 5).unwrap();
    let bound = stop_distance_bound(v_kill, v_brake, coast_steps);
    eprintln!(
        "stop: {:.3} m/s when the brake engaged; bound {:.2} mm, stopped within {:.2} mm",
        v_brake,
        bound * 1e3,
        stop_distance * 1e3
    );
    assert!(v_kill >= KILL_SPEED_M_S, "killed at speed ({v_kill} m/s)");
    assert!(
        stop_distance <= bound,
        "the EE stopped {:.2} mm from where commands ended, beyond the {:.2} mm bound",
        stop_distance * 1e3,
        bound * 1e3
    );
    assert!(
        rest_speed < REST_SPEED_M_S,
        "the braked arm still moved at {:.1} mm/s when the new controller took over",
        rest_speed * 1e3
    );

    // The new controller takes over from the held pose: torques ramp from zero at the 1 Nm/tick
    // rate limit and stay near the gravity-free hold (zero); the flange stays put.
    assert!(!new_commands.is_empty(), "commands from the new controller");
    assert!(
        first_max(1) <= 1.0 + 1e-9,
        "first command {:?}",
        new_commands[0]
    );
    assert!(first_max(10) <= 10.0 + 1e-9);
    assert!(
        first_max(u64::MAX) < 5.0,
        "torques in the first 500 ms up to {} Nm",
        first_max(u64::MAX)
    );
    assert!(!braked_again, "the new controller kept the arm released");
    assert!(
        drift < 0.002,
        "EE moved {:.2} mm in the first 500 ms after take-over",
        drift * 1e3
    );
    // The killed motion's target is stale (no executor sends it any more): the new controller
    // holds and does not resume the motion on its own.
    let tracking = new_arm_modes
        .iter()
        .filter(|&&m| m == ControlMode::Tracking as u32)
        .count();
    assert!(
        !new_arm_modes.is_empty(),
        "arm states from the new controller"
    );
    assert_eq!(tracking, 0, "the new controller resumed the old motion");

    // What the robot does is the executor's to say (docs/architecture.md section 1): a fresh target
    // stream, and only that, moves it on, from the held pose to the goal.
    let resumed = Instant::now();
    let stream = TargetStream::start(&station, "arm_test_targets_2", goal_pose);
    rec.poll_until(
        Duration::from_secs(10),
        "the arm never reached the goal",
        &log,
        |r| {
            r.newest()
                .is_some_and(|s| (flange(s) - goal).norm() < 0.002)
                && r.arm_states
                    .last()
                    .is_some_and(|a| a.mode == ControlMode::Tracking as u32)
        },
    );
    stream.stop();
    eprintln!(
        "resumed on a fresh target: at the goal {:.0} ms after the stream began",
        resumed.elapsed().as_secs_f64() * 1e3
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

/// The first state showing the last command the sim applied before it braked at `brake_seq`.
fn last_command_applied(rec: &Recording, brake_seq: u64) -> ArmHardwareState {
    let braked = rec.state(brake_seq).expect("the braked state");
    *rec.states
        .iter()
        .find(|s| s.applied_command_seq == braked.applied_command_seq)
        .expect("the state of the last command")
}

/// The sim's watchdog: steps without a command before it brakes (sim `BRAKE_AFTER_STEPS`).
const BRAKE_AFTER_STEPS: u64 = 20;
/// The sim's brake is a joint PD to the pose where it engaged (Kp 600/600/600/600/250/150/50
/// Nm/rad, Kd 50/50/50/50/20/15/5). Its slowest mode on this arm, from MuJoCo's joint-space
/// inertia at the start pose (armature included; generalised eigenvalues of M against Kp), has
/// 1/omega = 54.8 ms (omega = 18.3 rad/s); 60 ms leaves room for the inertia to change over a
/// few cm.
const BRAKE_SLOWEST_PERIOD_S: f64 = 0.060;
/// Kd = Kp / 12 on joints 1-4 gives that mode a damping ratio of omega / 24 = 0.76; 0.7 leaves
/// room.
const BRAKE_DAMPING_RATIO: f64 = 0.7;
/// Slower than this at the end of braking counts as stopped (the brake's damping ratio is about
/// 0.75, so a few hundred ms after engaging only mm/s are left).
const REST_SPEED_M_S: f64 = 0.01;

/// How far the flange may go after the last command: it coasts under that command's torque
/// until the brake engages, no faster than the faster of its speeds at either end (the torque is
/// constant, the motion a few mm); then the brake, a damped oscillator started at its rest point
/// with speed v, carries it to its peak `v / omega * exp(-zeta / sqrt(1 - zeta^2) * atan(sqrt(1 -
/// zeta^2) / zeta))` and no further.
fn stop_distance_bound(v_last_command: f64, v_brake: f64, coast_steps: u64) -> f64 {
    let coast = v_last_command.max(v_brake) * coast_steps as f64 * SIM_STEP_S;
    let zeta = BRAKE_DAMPING_RATIO;
    let damped = (1.0 - zeta * zeta).sqrt();
    let peak_fraction = (-zeta / damped * (damped / zeta).atan()).exp();
    coast + v_brake * BRAKE_SLOWEST_PERIOD_S * peak_fraction
}
