//! The arm controller's 1 kHz tick allocates nothing: hardware state in over the sim backend's
//! shared-memory topics, targets in at 15 Hz, torques out, arm state and heartbeats out. The test
//! plays the simulated robot in the same thread and counts every allocation that thread makes
//! while the controller runs 3000 ticks.

use arm::backend::SimArm;
use arm::{ArmController, ArmLoop};
use arm_control::PipelineConfig;
use station_msgs::{ArmHardwareState, ArmTarget, ControlMode, monotonic_ns};
use station_service::ScratchService;
use station_service::hardware::{HardwareConfig, SimArmDevice};
use std::time::Duration;

/// The Panda's usual ready pose.
const READY_Q: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

#[test]
fn a_controller_tick_allocates_nothing() {
    let mut station = ScratchService::new("arm_alloc").unwrap();
    let ipc = &station.ipc;
    // The test's side of the robot and of the station.
    let robot = SimArmDevice::open_arm(ipc).unwrap();
    let targets = ipc.publisher(&station_msgs::arm_target()).unwrap();
    let arm_states = ipc.subscriber(&station_msgs::arm_state()).unwrap();
    let state = |seq: u64| ArmHardwareState {
        seq,
        stamp_ns: monotonic_ns(),
        q_rad: READY_Q,
        mode: ControlMode::Tracking as u32,
        ..Default::default()
    };
    let hardware = HardwareConfig {
        first_state_timeout: Duration::from_secs(1),
        ..arm::HARDWARE
    };
    // As the arm service runs it: the Coriolis term of the arm with the hand is in the loop.
    let config = PipelineConfig {
        coriolis: Some(arm_control::PandaDynamics::with_payload(
            &station_config::HAND_PAYLOAD,
        )),
        ..PipelineConfig::default()
    };
    let controller = ArmController::configure(ipc, config).unwrap();
    let backend = SimArm::open_arm(ipc).unwrap();
    let mut arm = ArmLoop::configure(ipc, backend, controller, hardware).unwrap();
    // After the backend's reader exists: hardware topics keep no history.
    robot.send_state(&state(1)).unwrap();
    arm.activate().unwrap();
    let health = &mut station.health;
    // Warm-up. iceoryx2 sets up a writer's connection to a new reader in the writer's first send
    // after the reader appeared (allocating, and mapping the reader's queue): let every writer
    // here send once, the heartbeat included, before counting.
    std::thread::sleep(Duration::from_millis(101));
    let warm_up = robot
        .drive(&mut arm, health, 1, |k| state(k + 2), |_| {})
        .unwrap();
    assert_eq!(warm_up, 1);
    let start_pose = arm_states
        .latest()
        .unwrap()
        .expect("a first arm state")
        .ee_in_base;
    let target = |seq: u64, dx: f64| {
        let mut ee_target_in_base = start_pose;
        ee_target_in_base.position_m[0] += dx;
        ArmTarget {
            seq,
            stamp_ns: monotonic_ns(),
            ee_target_in_base,
            ..Default::default()
        }
    };
    targets.send(&target(1, 0.0)).unwrap();

    let mut states = 0u64;
    let ticks = 3000u64;
    let mut commands = 0;
    let allocations = allocation_counter::measure(|| {
        commands = robot
            .drive(
                &mut arm,
                health,
                ticks,
                |k| state(k + 3),
                |k| {
                    while arm_states.receive().unwrap().is_some() {
                        states += 1;
                    }
                    // A 15 Hz target, a few mm from the start pose.
                    if k % 66 == 0 {
                        let dx = 0.002 * ((k / 66) % 5) as f64;
                        targets.send(&target(k / 66 + 2, dx)).unwrap();
                    }
                    // Heartbeats are due every 100 ms: let some come due.
                    if k % 500 == 1 {
                        std::thread::sleep(Duration::from_millis(101));
                    }
                },
            )
            .unwrap();
        while arm_states.receive().unwrap().is_some() {
            states += 1;
        }
    })
    .count_total;
    assert_eq!(commands, ticks, "every state was answered");
    assert_eq!(states, ticks, "every tick published the arm state");
    assert!(
        health.heartbeats_sent() >= 5,
        "heartbeats went out during the ticks"
    );
    // The six 101 ms pauses starved the controller of states: each is a deadline miss.
    assert!(
        health.deadline_misses() >= 6,
        "{} deadline misses counted",
        health.deadline_misses()
    );
    assert_eq!(
        arm.controller().rejected_targets(),
        0,
        "every target was taken"
    );
    assert_eq!(allocations, 0, "{allocations} allocations in {ticks} ticks");
}
