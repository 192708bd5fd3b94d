//! The hand controller on the real hand's backend, against the fake servo bus on a pty: a
//! `hand/target` reaches the servos as goal positions and `hand/state` reads it back; a servo
//! that stops answering stops the loop with that servo named in the heartbeat, the way any
//! backend error is reported, and the hand's torque goes off.

// Joint arrays run in parallel (target, state, names): index loops read best.
#![allow(clippy::needless_range_loop)]

use hand::{HandController, HandLawConfig, HandLoop, TendonHandBackend, loop_settings};
use station_config::{HandBackendKind, HandSpec, TendonBusSpec};
use station_msgs::{HAND_ACTUATED, HandTarget, ServiceState, monotonic_ns};
use station_service::ScratchService;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tendon_hand::HandModel;
use tendon_hand::fake::{FakeBusConfig, FakeServoBus};

const HAND_FILE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/hands/tendon_hand/tendon_hand.toml"
);

const TARGET: [f64; HAND_ACTUATED] = [
    0.6, 0.3, 0.4, 0.5, // thumb
    0.1, 0.8, 0.9, // index
    0.0, 0.9, 0.8, // middle
    -0.1, 0.7, 1.0, // ring
    -0.2, 0.5, 0.6, // little
];

fn spec(bus: &FakeServoBus) -> HandSpec {
    HandSpec {
        backend: HandBackendKind::Tendon,
        // Generous (a station file allows at most 19 ms): the fake and the loop share two
        // loaded cores, and a starved fake thread must not read as a silent servo.
        state_timeout: Duration::from_millis(200),
        first_state_timeout: Duration::from_secs(1),
        tendon: Some(TendonBusSpec {
            port: bus.port_path().to_path_buf(),
            baud_rate: 4_000_000,
            rate_hz: 200,
            hand_file: PathBuf::from(HAND_FILE),
        }),
    }
}

fn open_loop(station: &ScratchService, bus: &FakeServoBus) -> HandLoop<TendonHandBackend> {
    let spec = spec(bus);
    let (hardware, law) = loop_settings(&spec, hand::HARDWARE, HandLawConfig::default());
    let backend =
        TendonHandBackend::open(spec.tendon.as_ref().unwrap(), &law.gains.tau_max).unwrap();
    let controller = HandController::configure(&station.ipc, law).unwrap();
    HandLoop::configure(&station.ipc, backend, controller, hardware)
        .and_then(|hand| hand.activated())
        .unwrap()
}

#[test]
fn a_target_reaches_the_servos_and_the_state_reads_it_back() {
    let mut station = ScratchService::new("hand_tendon_target").unwrap();
    let model = HandModel::load(HAND_FILE.as_ref()).unwrap();
    let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
    let mut hand = open_loop(&station, &bus);
    let targets = station.ipc.publisher(&station_msgs::hand_target()).unwrap();
    let states = station.ipc.subscriber(&station_msgs::hand_state()).unwrap();
    // 3 rad/s from the zero pose: 1 rad in a third of a second; two seconds are plenty.
    let mut state = None;
    for k in 0..400u64 {
        if k % 10 == 0 {
            targets
                .send(&HandTarget {
                    seq: k / 10 + 1,
                    stamp_ns: monotonic_ns(),
                    actuated_rad: TARGET,
                })
                .unwrap();
        }
        hand.step(&mut station.health).unwrap();
        while let Some(s) = states.receive().unwrap() {
            state = Some(*s.payload());
        }
    }
    let state = state.expect("hand/state published");
    for j in 0..HAND_ACTUATED {
        assert!(
            (state.actuated_rad[j] - TARGET[j]).abs() < 5e-3,
            "joint {j} ({}): {:.4} vs {:.4}",
            station_msgs::HAND_ACTUATED_NAMES[j],
            state.actuated_rad[j],
            TARGET[j]
        );
    }
    assert_eq!(
        state.joints_rad[7], state.joints_rad[6],
        "the index DIP reads its PIP"
    );
    // The goals on the bus are the driver's; the servos sit on them.
    let driver = hand.backend().driver();
    for (k, s) in driver.model().servos.iter().enumerate() {
        let fake = bus.servo(s.id);
        assert_eq!(
            fake.goal_position(),
            driver.goal_counts()[k],
            "servo {}",
            s.id
        );
        assert!(
            (fake.present_position() - fake.goal_position()).abs() <= 1,
            "servo {}",
            s.id
        );
    }
    assert_eq!(driver.total_position_clamps(), 0);
}

#[test]
fn a_servo_that_stops_answering_stops_the_loop_named_in_the_heartbeat() {
    let mut station = ScratchService::new("hand_tendon_silent").unwrap();
    let beats = station
        .ipc
        .subscriber(&station_msgs::heartbeat("hand_tendon_silent"))
        .unwrap();
    let model = HandModel::load(HAND_FILE.as_ref()).unwrap();
    let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
    let mut hand = open_loop(&station, &bus);
    let result = std::thread::scope(|s| {
        s.spawn(|| {
            std::thread::sleep(Duration::from_millis(300));
            bus.with_servo(9, |servo| servo.silent = true);
        });
        station_service::lifecycle::run(&mut station.health, &mut hand)
    });
    let e = result.unwrap_err().to_string();
    assert!(
        e.starts_with("hand: tendon backend: servo 9: no status packet"),
        "{e}"
    );
    assert!(
        e.contains("muscle group middle: joints middle_abd, middle_mcp"),
        "{e}"
    );
    let mut last = None;
    while let Some(b) = beats.receive().unwrap() {
        last = Some(*b.payload());
    }
    let beat = last.expect("a heartbeat");
    assert_eq!(
        ServiceState::from_code(beat.state),
        Some(ServiceState::Degraded)
    );
    assert!(
        beat.last_error
            .as_str()
            .starts_with("hand: tendon backend: servo 9: no status packet"),
        "{}",
        beat.last_error
    );
    // The driver turned the torque off at the error; dropping the loop does it again.
    drop(hand);
    let deadline = Instant::now() + Duration::from_secs(1);
    while bus.servos().iter().any(|s| s.id != 9 && s.torque_on()) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(bus.servos().iter().all(|s| s.id == 9 || !s.torque_on()));
}
