//! The arm controller's 1 kHz tick allocates nothing: hardware state in over the sim backend's
//! shared-memory topics, targets in at 15 Hz, torques out, arm state and heartbeats out. The test
//! plays the simulated robot in the same thread and counts every allocation that thread makes
//! while the controller runs 3000 ticks.

use arm::ArmController;
use arm::backend::SimBackend;
use arm_control::PipelineConfig;
use station_ipc::Ipc;
use station_ipc::resources::ScratchDomain;
use station_msgs::{ArmHardwareState, ArmTarget, ControlMode, monotonic_ns};
use station_service::Health;
use std::time::Duration;

/// The Panda's usual ready pose.
const READY_Q: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

#[test]
fn a_controller_tick_allocates_nothing() {
    let domain = ScratchDomain::new("armalloc");
    let ipc = Ipc::new("arm_alloc", &domain.settings).unwrap();
    let mut health = Health::new(&ipc, "arm_alloc").unwrap();
    // The test's side of the robot and of the station.
    let robot_state = ipc.publisher(&station_msgs::sim_arm_state()).unwrap();
    let robot_command = ipc.subscriber(&station_msgs::sim_arm_command()).unwrap();
    let targets = ipc.publisher(&station_msgs::arm_target()).unwrap();
    let arm_states = ipc.subscriber(&station_msgs::arm_state()).unwrap();

    let mut hardware = ArmHardwareState {
        q_rad: READY_Q,
        mode: ControlMode::Tracking as u32,
        ..Default::default()
    };
    let mut publish_state = |seq: u64| {
        hardware.seq = seq;
        hardware.stamp_ns = monotonic_ns();
        robot_state.send(&hardware).unwrap();
    };
    let backend = SimBackend::open(&ipc).unwrap();
    // After the backend's reader exists: hardware topics keep no history.
    publish_state(1);
    let mut controller = ArmController::start(
        &ipc,
        backend,
        PipelineConfig::default(),
        Duration::from_secs(1),
    )
    .unwrap();
    // Warm-up. iceoryx2 sets up a writer's connection to a new reader in the writer's first send
    // after the reader appeared (allocating, and mapping the reader's queue): let every writer
    // here send once, the heartbeat included, before counting.
    std::thread::sleep(Duration::from_millis(101));
    publish_state(2);
    controller
        .step(&mut health, Duration::from_millis(5))
        .unwrap();
    let start_pose = arm_states
        .latest()
        .unwrap()
        .expect("a first arm state")
        .ee_in_base;
    targets
        .send(&ArmTarget {
            seq: 1,
            stamp_ns: monotonic_ns(),
            ee_target_in_base: start_pose,
            ..Default::default()
        })
        .unwrap();
    while robot_command.receive().unwrap().is_some() {}

    let (mut commands, mut states) = (0u64, 0u64);
    let ticks = 3000u64;
    let allocations = allocation_counter::measure(|| {
        for k in 0..ticks {
            publish_state(k + 3);
            if k % 66 == 0 {
                // A 15 Hz target, a few mm from the start pose.
                let mut pose = start_pose;
                pose.position_m[0] += 0.002 * ((k / 66) % 5) as f64;
                targets
                    .send(&ArmTarget {
                        seq: k / 66 + 2,
                        stamp_ns: monotonic_ns(),
                        ee_target_in_base: pose,
                        ..Default::default()
                    })
                    .unwrap();
            }
            controller
                .step(&mut health, Duration::from_millis(5))
                .unwrap();
            while robot_command.receive().unwrap().is_some() {
                commands += 1;
            }
            while arm_states.receive().unwrap().is_some() {
                states += 1;
            }
            // Heartbeats are due every 100 ms: let some come due.
            if k % 500 == 0 {
                std::thread::sleep(Duration::from_millis(101));
            }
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
    assert_eq!(allocations, 0, "{allocations} allocations in {ticks} ticks");
}
