//! Encode/decode against byte fixtures produced by compiling libfranka-common e6aa0fc
//! (libfranka 0.9.2, kVersion 5) headers with g++: see fixtures/gen_fixtures.cpp.

use std::f64::consts::PI;

use franka_fci::wire::*;

const FIXTURES: &str = include_str!("fixtures/libfranka_0_9_2_v5.txt");

/// The bytes of the fixture line `name <size> <hex>`, checking the size the C++ sizeof gave.
fn fixture(name: &str) -> Vec<u8> {
    let line = FIXTURES
        .lines()
        .find(|l| l.split(' ').next() == Some(name))
        .unwrap_or_else(|| panic!("fixture {name} missing"));
    let mut parts = line.split(' ');
    parts.next();
    let size: usize = parts.next().unwrap().parse().unwrap();
    let hex = parts.next().unwrap();
    let bytes: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
        .collect();
    assert_eq!(bytes.len(), size, "fixture {name}: sizeof vs hex length");
    bytes
}

fn fixture_offset(name: &str) -> usize {
    let key = format!("offset {name} ");
    let line = FIXTURES.lines().find(|l| l.starts_with(&key)).unwrap();
    line[key.len()..].parse().unwrap()
}

/// The pattern gen_fixtures.cpp writes: the n-th array field (1-based) holds n*100 + i + 0.25.
fn pattern<const N: usize>(field: u32) -> [f64; N] {
    std::array::from_fn(|i| field as f64 * 100.0 + i as f64 + 0.25)
}

fn scalar(field: u32) -> f64 {
    field as f64 * 100.0 + 0.25
}

fn pattern_state() -> RobotState {
    let mut errors = RobotErrors::default();
    let mut reflex = RobotErrors::default();
    for i in 0..ROBOT_ERROR_COUNT {
        errors.0[i] = i % 3 == 0;
        reflex.0[i] = i % 5 == 0;
    }
    RobotState {
        message_id: 0x0102030405060708,
        O_T_EE: pattern(1),
        O_T_EE_d: pattern(2),
        F_T_EE: pattern(3),
        EE_T_K: pattern(4),
        F_T_NE: pattern(5),
        NE_T_EE: pattern(6),
        m_ee: scalar(7),
        I_ee: pattern(8),
        F_x_Cee: pattern(9),
        m_load: scalar(10),
        I_load: pattern(11),
        F_x_Cload: pattern(12),
        elbow: pattern(13),
        elbow_d: pattern(14),
        tau_J: pattern(15),
        tau_J_d: pattern(16),
        dtau_J: pattern(17),
        q: pattern(18),
        q_d: pattern(19),
        dq: pattern(20),
        dq_d: pattern(21),
        ddq_d: pattern(22),
        joint_contact: pattern(23),
        cartesian_contact: pattern(24),
        joint_collision: pattern(25),
        cartesian_collision: pattern(26),
        tau_ext_hat_filtered: pattern(27),
        O_F_ext_hat_K: pattern(28),
        K_F_ext_hat_K: pattern(29),
        O_dP_EE_d: pattern(30),
        O_ddP_O: pattern(31),
        elbow_c: pattern(32),
        delbow_c: pattern(33),
        ddelbow_c: pattern(34),
        O_T_EE_c: pattern(35),
        O_dP_EE_c: pattern(36),
        O_ddP_EE_c: pattern(37),
        theta: pattern(38),
        dtheta: pattern(39),
        motion_generator_mode: MotionGeneratorMode::JointVelocity,
        controller_mode: ControllerMode::ExternalController,
        errors,
        reflex_reason: reflex,
        robot_mode: RobotMode::Move,
        control_command_success_rate: 0.875,
    }
}

fn pattern_command() -> RobotCommand {
    RobotCommand {
        message_id: 0x1112131415161718,
        motion: MotionGeneratorCommand {
            q_c: pattern(1),
            dq_c: pattern(2),
            O_T_EE_c: pattern(3),
            O_dP_EE_c: pattern(4),
            elbow_c: pattern(5),
            valid_elbow: true,
            motion_generation_finished: false,
        },
        control: ControllerCommand {
            tau_J_d: pattern(6),
        },
    }
}

#[test]
fn sizes_match_the_cpp_structs() {
    assert_eq!(ROBOT_STATE_SIZE, 2373);
    assert_eq!(ROBOT_COMMAND_SIZE, 370);
    assert_eq!(fixture("RobotState").len(), ROBOT_STATE_SIZE);
    assert_eq!(fixture("RobotCommand").len(), ROBOT_COMMAND_SIZE);
    assert_eq!(COMMAND_HEADER_SIZE, 12);
    assert_eq!(fixture("CommandHeader").len(), COMMAND_HEADER_SIZE);
    assert_eq!(ConnectRequest::MESSAGE_SIZE, 16);
    assert_eq!(ConnectResponse::MESSAGE_SIZE, 15);
    assert_eq!(MoveRequest::MESSAGE_SIZE, 68);
    assert_eq!(MoveResponse::MESSAGE_SIZE, 13);
    assert_eq!(StopMoveRequest::MESSAGE_SIZE, 12);
    assert_eq!(StopMoveResponse::MESSAGE_SIZE, 13);
    assert_eq!(PROTOCOL_VERSION, 5);
    assert_eq!(COMMAND_PORT, 1337);
}

#[test]
fn robot_state_encodes_to_the_fixture_bytes() {
    let mut bytes = [0u8; ROBOT_STATE_SIZE];
    pattern_state().encode(&mut bytes);
    assert_eq!(bytes.to_vec(), fixture("RobotState"));
}

#[test]
fn robot_state_decodes_the_fixture() {
    let decoded = RobotState::decode(&fixture("RobotState")).unwrap();
    assert_eq!(decoded, pattern_state());
    assert_eq!(
        decoded.errors.active_names().next(),
        Some("joint_position_limits_violation")
    );
    assert_eq!(decoded.reflex_reason.active_names().count(), 9);
}

#[test]
fn robot_state_field_offsets_match_offsetof() {
    let bytes = fixture("RobotState");
    let f64_at = |at: usize| f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
    assert_eq!(f64_at(fixture_offset("RobotState.q")), pattern::<7>(18)[0]);
    assert_eq!(f64_at(fixture_offset("RobotState.dq")), pattern::<7>(20)[0]);
    assert_eq!(
        f64_at(fixture_offset("RobotState.tau_J")),
        pattern::<7>(15)[0]
    );
    assert_eq!(
        f64_at(fixture_offset("RobotState.O_F_ext_hat_K")),
        pattern::<6>(28)[0]
    );
    assert_eq!(
        f64_at(fixture_offset("RobotState.control_command_success_rate")),
        0.875
    );
    assert_eq!(
        bytes[fixture_offset("RobotState.robot_mode")],
        RobotMode::Move.to_wire()
    );
    assert_eq!(fixture_offset("RobotState.robot_mode"), 2364);
    assert_eq!(fixture_offset("RobotState.errors"), 2282);
}

#[test]
fn robot_command_matches_the_fixture_both_ways() {
    let mut bytes = [0u8; ROBOT_COMMAND_SIZE];
    pattern_command().encode(&mut bytes);
    assert_eq!(bytes.to_vec(), fixture("RobotCommand"));
    assert_eq!(
        RobotCommand::decode(&fixture("RobotCommand")).unwrap(),
        pattern_command()
    );
    assert_eq!(fixture_offset("RobotCommand.control"), 314);
}

#[test]
fn command_header_round_trip() {
    let header = CommandHeader {
        command: Command::Move,
        command_id: 0x01020304,
        size: 68,
    };
    let mut bytes = [0u8; COMMAND_HEADER_SIZE];
    header.encode(&mut bytes);
    assert_eq!(bytes.to_vec(), fixture("CommandHeader"));
    assert_eq!(CommandHeader::decode(&bytes).unwrap(), header);
}

/// Encodes `payload` with `command_id`, compares with the fixture, decodes the fixture back.
fn check_tcp<P: TcpPayload + PartialEq + std::fmt::Debug>(name: &str, command_id: u32, payload: P) {
    let expected = fixture(name);
    assert_eq!(
        encode_message(command_id, &payload),
        expected,
        "{name} encode"
    );
    let (header, decoded) = decode_message::<P>(&expected).unwrap();
    assert_eq!(header.command_id, command_id, "{name} command_id");
    assert_eq!(header.size as usize, P::MESSAGE_SIZE, "{name} size");
    assert_eq!(decoded, payload, "{name} decode");
}

#[test]
fn tcp_messages_match_the_fixtures() {
    check_tcp(
        "ConnectRequest",
        0,
        ConnectRequest {
            version: 5,
            udp_port: 50123,
        },
    );
    check_tcp(
        "ConnectResponse",
        0,
        ConnectResponse {
            status: ConnectStatus::Success,
            version: 5,
        },
    );
    check_tcp(
        "ConnectResponseIncompatible",
        7,
        ConnectResponse {
            status: ConnectStatus::IncompatibleLibraryVersion,
            version: 5,
        },
    );
    check_tcp("MoveRequest", 1, MoveRequest::TORQUE_CONTROL);
    check_tcp(
        "MoveResponse",
        1,
        MoveResponse {
            status: MoveStatus::MotionStarted,
        },
    );
    check_tcp("StopMoveRequest", 2, StopMoveRequest);
    check_tcp(
        "StopMoveResponse",
        2,
        StopMoveResponse {
            status: StopMoveStatus::Success,
        },
    );
    assert_eq!(Deviation::LIBFRANKA_DEFAULT.elbow, 2.0 * PI);
}

#[test]
fn setter_and_recovery_messages_match_the_fixtures() {
    // gen_fixtures.cpp numbers the fields 1..8 (collision) and 1..2 (load) like the state's.
    check_tcp(
        "SetCollisionBehaviorRequest",
        3,
        SetCollisionBehaviorRequest {
            lower_torque_thresholds_acceleration: pattern(1),
            upper_torque_thresholds_acceleration: pattern(2),
            lower_torque_thresholds_nominal: pattern(3),
            upper_torque_thresholds_nominal: pattern(4),
            lower_force_thresholds_acceleration: pattern(5),
            upper_force_thresholds_acceleration: pattern(6),
            lower_force_thresholds_nominal: pattern(7),
            upper_force_thresholds_nominal: pattern(8),
        },
    );
    check_tcp(
        "SetCollisionBehaviorResponse",
        3,
        SetCollisionBehaviorResponse {
            status: SetterStatus::InvalidArgumentRejected,
        },
    );
    check_tcp(
        "SetLoadRequest",
        4,
        SetLoadRequest {
            m_load: 0.705,
            F_x_Cload: pattern(1),
            I_load: pattern(2),
        },
    );
    check_tcp(
        "SetLoadResponse",
        4,
        SetLoadResponse {
            status: SetterStatus::Success,
        },
    );
    check_tcp(
        "AutomaticErrorRecoveryRequest",
        5,
        AutomaticErrorRecoveryRequest,
    );
    check_tcp(
        "AutomaticErrorRecoveryResponse",
        5,
        AutomaticErrorRecoveryResponse {
            status: ErrorRecoveryStatus::ManualErrorRecoveryRequiredRejected,
        },
    );
    assert_eq!(SetCollisionBehaviorRequest::MESSAGE_SIZE, 428);
    assert_eq!(SetLoadRequest::MESSAGE_SIZE, 116);
}

#[test]
fn wrong_lengths_are_refused_with_the_message_name() {
    let state = fixture("RobotState");
    let err = RobotState::decode(&state[..ROBOT_STATE_SIZE - 1]).unwrap_err();
    assert_eq!(
        err,
        WireError::WrongLength {
            message: "RobotState",
            expected: 2373,
            actual: 2372
        }
    );
    let err = RobotCommand::decode(&[0u8; 371]).unwrap_err();
    assert!(
        err.to_string()
            .contains("RobotCommand: expected 370 bytes, got 371"),
        "{err}"
    );
    let err = decode_message::<ConnectResponse>(&fixture("ConnectRequest")).unwrap_err();
    assert!(
        matches!(
            err,
            WireError::WrongLength {
                message: "Connect::Response",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn invalid_enums_and_bools_name_the_field() {
    let mut state = fixture("RobotState");
    state[fixture_offset("RobotState.robot_mode")] = 42;
    let err = RobotState::decode(&state).unwrap_err();
    assert_eq!(
        err,
        WireError::InvalidEnum {
            message: "RobotState",
            field: "robot_mode",
            value: 42
        }
    );

    let mut state = fixture("RobotState");
    state[fixture_offset("RobotState.reflex_reason") + 3] = 2;
    let err = RobotState::decode(&state).unwrap_err();
    assert_eq!(
        err,
        WireError::InvalidBool {
            message: "RobotState",
            field: "reflex_reason",
            value: 2
        }
    );

    let mut command = fixture("RobotCommand");
    command[fixture_offset("RobotCommand.control") - 1] = 7; // motion_generation_finished
    let err = RobotCommand::decode(&command).unwrap_err();
    assert!(
        err.to_string()
            .contains("motion.motion_generation_finished"),
        "{err}"
    );
}

#[test]
fn tcp_header_inconsistencies_are_refused() {
    let mut wrong_size = fixture("MoveResponse");
    wrong_size[8] = 14;
    assert_eq!(
        decode_message::<MoveResponse>(&wrong_size).unwrap_err(),
        WireError::HeaderSizeMismatch {
            message: "Move::Response",
            declared: 14,
            expected: 13
        }
    );
    let stop = fixture("StopMoveResponse");
    assert_eq!(
        decode_message::<MoveResponse>(&stop).unwrap_err(),
        WireError::UnexpectedCommand {
            message: "Move::Response",
            expected: Command::Move,
            actual: Command::StopMove,
        }
    );
    let mut unknown = fixture("MoveResponse");
    unknown[0] = 99;
    assert!(matches!(
        decode_message::<MoveResponse>(&unknown).unwrap_err(),
        WireError::InvalidEnum {
            field: "command",
            value: 99,
            ..
        }
    ));
    let mut bad_status = fixture("MoveResponse");
    bad_status[12] = 10;
    assert!(matches!(
        decode_message::<MoveResponse>(&bad_status).unwrap_err(),
        WireError::InvalidEnum {
            field: "status",
            value: 10,
            ..
        }
    ));
}

#[test]
fn error_names_are_the_41_v5_flags() {
    assert_eq!(ROBOT_ERROR_NAMES.len(), 41);
    assert_eq!(
        RobotErrors::index_of("communication_constraints_violation"),
        Some(25)
    );
    assert_eq!(ROBOT_ERROR_NAMES[40], "base_acceleration_invalid_reading");
}
