//! The driver against the fake servo bus on a pseudo-terminal: start-up order (torque on only
//! after the positions were read and set as goals), a joint target reaching the servos and
//! reading back, limits, faults that name the servo, and the torque off at the end.

use station_msgs::HAND_ACTUATED;
use std::path::Path;
use std::time::{Duration, Instant};
use tendon_hand::control_table::{GOAL_CURRENT, GOAL_POSITION, PRESENT_POSITION, TORQUE_ENABLE};
use tendon_hand::fake::{BusEvent, FakeBusConfig, FakeServoBus};
use tendon_hand::{BusConfig, DriverError, HandModel, ServoFault, TendonHand};

const HAND_FILE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/hands/tendon_hand/tendon_hand.toml"
);
/// Generous: the pty and both threads share two loaded cores.
const READ_TIMEOUT: Duration = Duration::from_millis(100);
/// One servo count (1.5 mrad) is up to 2.5 mrad of a thumb IP (moment arm 5 mm on an 8 mm spool,
/// less the MCP's share): the goal and the reading are each rounded to a count.
const JOINT_TOLERANCE_RAD: f64 = 5e-3;
const TORQUE_LIMIT_NM: [f64; HAND_ACTUATED] = [1.0; HAND_ACTUATED];

fn model() -> HandModel {
    HandModel::load(Path::new(HAND_FILE)).unwrap()
}

fn open(model: HandModel) -> (FakeServoBus, Result<TendonHand, DriverError>) {
    let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
    let config = BusConfig {
        port: bus.port_path().to_path_buf(),
        baud_rate: 4_000_000,
        rate_hz: 200.0,
    };
    let hand = TendonHand::open(model, &config, &TORQUE_LIMIT_NM);
    (bus, hand)
}

/// Whether every servo (but `except`) has its torque off within a second: a sync write is not
/// answered, so the test waits for the fake to take it.
fn torque_goes_off(bus: &FakeServoBus, except: Option<u8>) -> bool {
    let deadline = Instant::now() + Duration::from_secs(1);
    loop {
        let off = bus
            .servos()
            .iter()
            .filter(|s| Some(s.id) != except)
            .all(|s| !s.torque_on());
        if off || Instant::now() > deadline {
            return off;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A pose inside every joint's range.
const POSE: [f64; HAND_ACTUATED] = [
    0.8, 0.4, 0.5, 0.6, // thumb
    0.1, 1.0, 1.2, // index
    0.0, 1.1, 0.9, // middle
    -0.1, 0.7, 1.3, // ring
    -0.2, 0.4, 0.5, // little
];

/// Commands `q` until the state reads it back (or 2 s pass); returns the last state.
fn settle(hand: &mut TendonHand, q: &[f64; HAND_ACTUATED]) -> [f64; HAND_ACTUATED] {
    let started = Instant::now();
    loop {
        hand.command(q).unwrap();
        let state = hand.read(READ_TIMEOUT).unwrap().q_rad;
        let worst = (0..HAND_ACTUATED)
            .map(|j| (state[j] - q[j]).abs())
            .fold(0.0, f64::max);
        if worst < JOINT_TOLERANCE_RAD || started.elapsed() > Duration::from_secs(2) {
            return state;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn start_up_reads_the_positions_sets_them_as_goals_then_turns_the_torque_on() {
    let model = model();
    let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
    // Someone left a finger bent: the hand must be taken over there, not pulled to zero.
    bus.with_servo(7, |s| s.set_position(2048 - 900));
    let config = BusConfig {
        port: bus.port_path().to_path_buf(),
        baud_rate: 4_000_000,
        rate_hz: 200.0,
    };
    let hand = TendonHand::open(model, &config, &TORQUE_LIMIT_NM).unwrap();
    assert!(hand.torque_on());
    let events = bus.events();
    let position = |e: &BusEvent| matches!(e, BusEvent::SyncRead { address, .. } if *address <= PRESENT_POSITION && *address + 10 > PRESENT_POSITION);
    let goal = |e: &BusEvent| matches!(e, BusEvent::SyncWrite { address, .. } if *address == GOAL_POSITION);
    let torque_on = |e: &BusEvent| matches!(e, BusEvent::SyncWrite { address, writes } if *address == TORQUE_ENABLE && writes.iter().all(|(_, d)| d == &[1]));
    let at = |f: &dyn Fn(&BusEvent) -> bool| events.iter().position(f).unwrap();
    assert!(at(&position) < at(&goal), "{events:#?}");
    assert!(at(&goal) < at(&torque_on), "{events:#?}");
    for s in bus.servos() {
        assert!(s.torque_on(), "servo {}", s.id);
        assert_eq!(
            s.operating_mode(),
            5,
            "servo {}: current-based position",
            s.id
        );
        assert_eq!(
            s.goal_position(),
            s.present_position(),
            "servo {} jumped",
            s.id
        );
        assert!(s.goal_current() > 0, "servo {}", s.id);
    }
    assert_eq!(bus.servo(7).goal_position(), 2048 - 900);
    // The goal currents went out in one sync write, below each servo's limit.
    assert!(
        events
            .iter()
            .any(|e| matches!(e, BusEvent::SyncWrite { address, .. } if *address == GOAL_CURRENT))
    );
    for k in 0..16 {
        let (units, clamped) = hand.goal_current(k);
        assert!(
            !clamped && f64::from(units) * 2.69 < 1500.0,
            "servo {k}: {units}"
        );
    }
}

#[test]
fn a_joint_target_moves_the_servos_and_reads_back() {
    let (bus, hand) = open(model());
    let mut hand = hand.unwrap();
    let state = settle(&mut hand, &POSE);
    for j in 0..HAND_ACTUATED {
        assert!(
            (state[j] - POSE[j]).abs() < JOINT_TOLERANCE_RAD,
            "joint {j}: {} vs {}",
            state[j],
            POSE[j]
        );
    }
    // Index MCP servo 7 (the PIP pair): -(6 mcp + 6 pip) / 8 rad, less the slack it pulls in.
    let rad_per_count = std::f64::consts::TAU / 4096.0;
    let kinematic = -(6.0 * 1.0 + 6.0 * 1.2) / 8.0 / rad_per_count;
    let take_up = 0.2 / 8.0 / rad_per_count;
    let want = 2048.0 + kinematic - take_up;
    let got = f64::from(bus.servo(7).present_position());
    assert!(
        (got - want).abs() <= 1.0,
        "servo 7 at {got}, want {want:.1}"
    );
    assert_eq!(hand.total_position_clamps(), 0);
}

#[test]
fn a_status_packet_that_needs_byte_stuffing_reads_right() {
    let model = model();
    let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
    // Position 2045 (FD 07 00 00) after a velocity of -1 (FF FF FF FF): the reply carries
    // FF FF FF FD, which the servo stuffs to FF FF FF FD FD.
    bus.with_servo(5, |s| {
        s.set_position(2045);
        s.reported_velocity = Some(-1);
    });
    let config = BusConfig {
        port: bus.port_path().to_path_buf(),
        baud_rate: 4_000_000,
        rate_hz: 200.0,
    };
    let mut hand = TendonHand::open(model, &config, &TORQUE_LIMIT_NM).unwrap();
    let feedback = hand.read(READ_TIMEOUT).unwrap();
    assert_eq!(hand.goal_counts()[0], 2045, "servo 5's position read whole");
    // Servo 5 alone 3 counts off zero: the index abduction and MCP split it.
    assert!(feedback.q_rad[4].abs() > 1e-3 && feedback.q_rad[5].abs() > 1e-3);
    assert!(
        feedback.dq_rad_s[5] != 0.0,
        "its velocity of -1 unit came through"
    );
}

#[test]
fn a_goal_beyond_a_servos_limits_is_clamped_and_counted() {
    let text = std::fs::read_to_string(HAND_FILE)
        .unwrap()
        .replace(
            "position_limits_count = [[-2500, 2500], [-2500, 2500], [-2500, 2500]]\ncurrent_limit_ma = [1500.0, 1500.0, 1500.0]\n\n# Middle",
            "position_limits_count = [[-2500, 2500], [-2500, 2500], [-500, 2500]]\ncurrent_limit_ma = [1500.0, 1500.0, 100.0]\n\n# Middle",
        );
    let model = HandModel::parse(&text, Path::new(HAND_FILE)).unwrap();
    let (bus, hand) = open(model);
    let mut hand = hand.unwrap();
    // Servo 7 may go 500 counts below its zero: the pose asks for about 1650.
    for _ in 0..5 {
        hand.command(&POSE).unwrap();
        hand.read(READ_TIMEOUT).unwrap();
    }
    assert_eq!(hand.position_clamps(2), 5);
    assert_eq!(hand.total_position_clamps(), 5);
    assert_eq!(bus.servo(7).goal_position(), 2048 - 500);
    // Its current limit (100 mA) is below what the torque limits ask for: cut and noted.
    let (units, clamped) = hand.goal_current(2);
    assert!(clamped);
    assert_eq!(units, (100.0f64 / 2.69).floor() as u16);
    assert_eq!(bus.servo(7).goal_current(), units);
}

#[test]
fn a_bad_crc_names_the_servo_and_turns_the_torque_off() {
    let (bus, hand) = open(model());
    let mut hand = hand.unwrap();
    bus.with_servo(9, |s| s.corrupt_replies = 1);
    let e = hand.read(READ_TIMEOUT).unwrap_err();
    let text = e.to_string();
    assert!(
        matches!(
            e,
            DriverError::Servo {
                id: 9,
                fault: ServoFault::BadCrc { .. },
                ..
            }
        ),
        "{text}"
    );
    assert!(
        text.starts_with("servo 9: status packet with a bad CRC"),
        "{text}"
    );
    assert!(
        text.contains("muscle group middle: joints middle_abd, middle_mcp; tendons 16, 17"),
        "{text}"
    );
    assert!(torque_goes_off(&bus, None), "torque off after the error");
    assert!(matches!(hand.command(&POSE), Err(DriverError::TorqueOff)));
}

#[test]
fn an_error_number_and_a_hardware_error_name_the_servo() {
    let (bus, hand) = open(model());
    let mut hand = hand.unwrap();
    bus.with_servo(12, |s| s.error_number = 4);
    let text = hand.read(READ_TIMEOUT).unwrap_err().to_string();
    assert!(
        text.starts_with("servo 12: refused the instruction: data range error (error byte 0x04)"),
        "{text}"
    );
    assert!(text.contains("muscle group ring"), "{text}");

    let (bus, hand) = open(model());
    let mut hand = hand.unwrap();
    // Overload: the servo drops its torque and flags every status packet.
    bus.with_servo(3, |s| s.set_hardware_error(0x20));
    let e = hand.read(READ_TIMEOUT).unwrap_err();
    let text = e.to_string();
    assert!(
        text.starts_with("servo 3: hardware error: overload (status 0x20)"),
        "{text}"
    );
    assert!(
        text.contains("muscle group thumb: joints thumb_mcp; tendons 4, 5"),
        "{text}"
    );

    // And a servo still in that error refuses the next start.
    let model = model();
    let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
    bus.with_servo(3, |s| s.set_hardware_error(0x04));
    let config = BusConfig {
        port: bus.port_path().to_path_buf(),
        baud_rate: 4_000_000,
        rate_hz: 200.0,
    };
    let text = TendonHand::open(model, &config, &TORQUE_LIMIT_NM)
        .err()
        .unwrap()
        .to_string();
    assert!(
        text.starts_with("servo 3: hardware error: overheating"),
        "{text}"
    );
    assert!(torque_goes_off(&bus, None));
}

#[test]
fn a_servo_that_stops_answering_is_named() {
    let (bus, hand) = open(model());
    let mut hand = hand.unwrap();
    hand.read(READ_TIMEOUT).unwrap();
    // The last servo of the sync read (groups in name order: the thumb IP's): nothing comes
    // back at all.
    bus.with_servo(4, |s| s.silent = true);
    let text = hand
        .read(Duration::from_millis(20))
        .unwrap_err()
        .to_string();
    assert!(
        text.starts_with("servo 4: no status packet within"),
        "{text}"
    );
    assert!(
        text.contains("muscle group thumb: joints thumb_mcp, thumb_ip"),
        "{text}"
    );
    assert!(torque_goes_off(&bus, Some(4)));

    // One in the middle: the next servo's reply comes in its place.
    let (bus, hand) = open(model());
    let mut hand = hand.unwrap();
    bus.with_servo(6, |s| s.silent = true);
    let text = hand.read(READ_TIMEOUT).unwrap_err().to_string();
    assert!(
        text.starts_with(
            "servo 6: no status packet (servo 7, after it in the sync read, answered instead)"
        ),
        "{text}"
    );

    // And a hand whose servo is silent does not start.
    let model = model();
    let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
    bus.with_servo(4, |s| s.silent = true);
    let config = BusConfig {
        port: bus.port_path().to_path_buf(),
        baud_rate: 4_000_000,
        rate_hz: 200.0,
    };
    let text = TendonHand::open(model, &config, &TORQUE_LIMIT_NM)
        .err()
        .unwrap()
        .to_string();
    assert!(
        text.starts_with("servo 4: no status packet within"),
        "{text}"
    );
}

#[test]
fn the_torque_is_off_after_shutdown_and_after_drop() {
    let (bus, hand) = open(model());
    let mut hand = hand.unwrap();
    settle(&mut hand, &POSE);
    hand.shutdown().unwrap();
    assert!(torque_goes_off(&bus, None));
    assert!(matches!(hand.command(&POSE), Err(DriverError::TorqueOff)));

    let (bus, hand) = open(model());
    let hand = hand.unwrap();
    assert!(bus.servos().iter().all(|s| s.torque_on()));
    drop(hand);
    assert!(torque_goes_off(&bus, None), "drop turned the torque off");
}

#[test]
fn a_rate_the_bus_cannot_carry_is_refused_at_start() {
    let model = model();
    let bus = FakeServoBus::start(FakeBusConfig::at_zero(&model)).unwrap();
    let config = BusConfig {
        port: bus.port_path().to_path_buf(),
        baud_rate: 57_600,
        rate_hz: 500.0,
    };
    let text = TendonHand::open(model, &config, &TORQUE_LIMIT_NM)
        .err()
        .unwrap()
        .to_string();
    // 460 bytes a cycle at 57600 baud: about 80 ms, not 2.
    assert!(
        text.starts_with("a bus cycle of 16 servos at 57600 baud takes about"),
        "{text}"
    );
    assert!(torque_goes_off(&bus, None));
}
