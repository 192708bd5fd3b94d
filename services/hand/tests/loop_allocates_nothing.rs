//! The hand controller's 1 kHz tick allocates nothing: hardware state in over the sim backend's
//! shared-memory topics, targets in at 15 Hz, torques out, hand state and heartbeats out. The
//! test plays the simulated hand in the same thread and counts every allocation that thread makes
//! while the controller runs 3000 ticks.

use hand::HandController;
use hand::backend::SimHandBackend;
use hand::law::HandLawConfig;
use station_ipc::Ipc;
use station_ipc::resources::ScratchDomain;
use station_msgs::{ControlMode, HAND_ACTUATED, HandHardwareState, HandTarget, monotonic_ns};
use station_service::Health;
use std::time::Duration;

#[test]
fn a_controller_tick_allocates_nothing() {
    let domain = ScratchDomain::new("handalloc");
    let ipc = Ipc::new("hand_alloc", &domain.settings).unwrap();
    let mut health = Health::new(&ipc, "hand_alloc").unwrap();
    let hand_state = ipc.publisher(&station_msgs::sim_hand_state()).unwrap();
    let hand_command = ipc.subscriber(&station_msgs::sim_hand_command()).unwrap();
    let targets = ipc.publisher(&station_msgs::hand_target()).unwrap();
    let hand_states = ipc.subscriber(&station_msgs::hand_state()).unwrap();

    let mut hardware = HandHardwareState {
        mode: ControlMode::Tracking as u32,
        ..Default::default()
    };
    let mut publish_state = |seq: u64| {
        hardware.seq = seq;
        hardware.stamp_ns = monotonic_ns();
        hand_state.send(&hardware).unwrap();
    };
    let backend = SimHandBackend::open(&ipc).unwrap();
    // After the backend's reader exists: hardware topics keep no history.
    publish_state(1);
    let mut controller = HandController::start(
        &ipc,
        backend,
        HandLawConfig::default(),
        Duration::from_secs(1),
    )
    .unwrap();
    let target = |seq: u64, flex: f64| HandTarget {
        seq,
        stamp_ns: monotonic_ns(),
        actuated_rad: [flex; HAND_ACTUATED],
    };
    // Warm-up. iceoryx2 sets up a writer's connection to a new reader in the writer's first send
    // after the reader appeared: let every writer here send once, the heartbeat included.
    std::thread::sleep(Duration::from_millis(101));
    publish_state(2);
    targets.send(&target(1, 0.0)).unwrap();
    controller
        .step(&mut health, Duration::from_millis(5))
        .unwrap();
    while hand_command.receive().unwrap().is_some() {}
    while hand_states.receive().unwrap().is_some() {}

    let (mut commands, mut states) = (0u64, 0u64);
    let ticks = 3000u64;
    let allocations = allocation_counter::measure(|| {
        for k in 0..ticks {
            publish_state(k + 3);
            if k % 66 == 0 {
                // A 15 Hz target: a slow closing and opening of every joint.
                let flex = 0.05 * ((k / 66) % 5) as f64;
                targets.send(&target(k / 66 + 2, flex)).unwrap();
            }
            controller
                .step(&mut health, Duration::from_millis(5))
                .unwrap();
            while hand_command.receive().unwrap().is_some() {
                commands += 1;
            }
            while hand_states.receive().unwrap().is_some() {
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
    assert_eq!(states, ticks, "every tick published the hand state");
    assert_eq!(controller.rejected_targets(), 0, "every target was taken");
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
