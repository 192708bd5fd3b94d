//! The hand controller's 1 kHz tick allocates nothing: hardware state in over the sim backend's
//! shared-memory topics, targets in at 15 Hz, torques out, hand state and heartbeats out. The
//! test plays the simulated hand in the same thread and counts every allocation that thread makes
//! while the controller runs 3000 ticks, with pauses that starve it of states.

use hand::law::HandLawConfig;
use hand::{HandController, HandLoop, SimHand};
use station_msgs::{ControlMode, HAND_ACTUATED, HandHardwareState, HandTarget, monotonic_ns};
use station_service::ScratchService;
use station_service::hardware::{HardwareConfig, SimHandDevice};
use std::time::Duration;

#[test]
fn a_controller_tick_allocates_nothing() {
    let mut station = ScratchService::new("hand_alloc").unwrap();
    let ipc = &station.ipc;
    let hand_device = SimHandDevice::open_hand(ipc).unwrap();
    let targets = ipc.publisher(&station_msgs::hand_target()).unwrap();
    let hand_states = ipc.subscriber(&station_msgs::hand_state()).unwrap();
    let hardware_state = |seq: u64| HandHardwareState {
        seq,
        stamp_ns: monotonic_ns(),
        mode: ControlMode::Tracking as u32,
        ..Default::default()
    };
    let target = |seq: u64, flex: f64| HandTarget {
        seq,
        stamp_ns: monotonic_ns(),
        actuated_rad: [flex; HAND_ACTUATED],
    };
    let config = HardwareConfig {
        first_state_timeout: Duration::from_secs(1),
        ..hand::HARDWARE
    };
    let backend = SimHand::open_hand(ipc).unwrap();
    // Hardware topics keep no history: the first state goes out once the backend reads.
    hand_device.send_state(&hardware_state(1)).unwrap();
    let controller = HandController::configure(ipc, HandLawConfig::default()).unwrap();
    let mut hand = HandLoop::configure(ipc, backend, controller, config)
        .and_then(|hand| hand.activated())
        .unwrap();
    let health = &mut station.health;
    // iceoryx2 connects a writer to a new reader in its first send after the reader appeared:
    // one tick (and one heartbeat) before counting, so every writer here has sent once.
    std::thread::sleep(Duration::from_millis(101));
    targets.send(&target(1, 0.0)).unwrap();
    hand_device
        .drive(&mut hand, health, 1, |k| hardware_state(k + 2), |_| {})
        .unwrap();
    while hand_states.receive().unwrap().is_some() {}

    let ticks = 3000u64;
    let (mut answered, mut published) = (0, 0u64);
    let allocations = allocation_counter::measure(|| {
        let mut count_published = || {
            while hand_states.receive().unwrap().is_some() {
                published += 1;
            }
        };
        answered = hand_device
            .drive(
                &mut hand,
                health,
                ticks,
                |k| hardware_state(k + 3),
                |k| {
                    count_published();
                    if k % 500 == 1 {
                        // Starve the loop past a heartbeat period.
                        std::thread::sleep(Duration::from_millis(101));
                    }
                    if k % 66 == 0 {
                        // Every joint closes and opens slowly at 15 Hz.
                        let flex = 0.05 * ((k / 66) % 5) as f64;
                        targets.send(&target(k / 66 + 2, flex)).unwrap();
                    }
                },
            )
            .unwrap();
        count_published();
    })
    .count_total;
    assert_eq!(answered, ticks, "each state got its command");
    assert_eq!(published, ticks, "each tick published hand/state");
    assert_eq!(hand.controller().rejected_targets(), 0, "no target refused");
    assert!(health.heartbeats_sent() >= 5, "heartbeats during the run");
    // Each of the six 101 ms pauses is one deadline miss.
    let misses = health.deadline_misses();
    assert!(misses >= 6, "{misses} deadline misses");
    assert_eq!(allocations, 0, "{allocations} allocations in {ticks} ticks");
}
