//! The settings and the error recovery of a session against the fake robot: what the client
//! sends, what the robot answers, and that a robot stopped by a reflex moves again only after
//! AutomaticErrorRecovery.

use std::io::Write;
use std::net::{IpAddr, Ipv4Addr, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

use franka_fci::fake_server::{FakeFciServer, FakeRobotConfig, RecordedTcpCommand};
use franka_fci::wire::{
    ConnectRequest, ErrorRecoveryStatus, MoveRequest, MoveStatus, ROBOT_COMMAND_SIZE,
    ROBOT_STATE_SIZE, RobotCommand, RobotMode, RobotState, SetCollisionBehaviorRequest,
    SetLoadRequest, SetterStatus, encode_message,
};
use franka_fci::{ClientConfig, FciClient, FciError};

const LOOPBACK: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);

fn connect(server: &FakeFciServer) -> FciClient {
    let config = ClientConfig {
        tcp_port: server.tcp_port(),
        connect_timeout: Duration::from_secs(2),
        response_timeout: Duration::from_secs(2),
    };
    FciClient::connect(LOOPBACK, config).expect("connects to the fake robot")
}

fn thresholds() -> SetCollisionBehaviorRequest {
    SetCollisionBehaviorRequest::uniform(
        [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0],
        [30.0, 30.0, 28.0, 28.0, 26.0, 24.0, 22.0],
        [20.0, 20.0, 20.0, 25.0, 25.0, 25.0],
        [30.0, 30.0, 30.0, 35.0, 35.0, 35.0],
    )
}

fn hand_load() -> SetLoadRequest {
    SetLoadRequest {
        m_load: 0.705,
        F_x_Cload: [0.0056, 0.0009, 0.0768],
        I_load: [
            2.07e-3, -4.4e-5, 6.0e-5, -4.4e-5, 2.37e-3, 1.8e-5, 6.0e-5, 1.8e-5, 7.2e-4,
        ],
    }
}

/// Answers states with zero torque until `until` says stop (or an error ends control).
fn hold_until(
    client: &mut FciClient,
    mut state: RobotState,
    mut until: impl FnMut(&RobotState) -> bool,
) -> Result<RobotState, FciError> {
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        if client.is_controlling() {
            client.send_torques(state.message_id, &[0.0; 7])?;
        }
        if until(&state) {
            return Ok(state);
        }
        state = client.receive_state(Duration::from_millis(500))?;
    }
    panic!(
        "condition not reached in 5 s (robot mode {:?})",
        state.robot_mode
    );
}

/// Starts torque control and answers states until the fake's reflex ends it.
fn run_into_reflex(
    client: &mut FciClient,
    server: &FakeFciServer,
    trigger: impl Fn(&FakeFciServer),
) -> FciError {
    let state = client.start_torque_control().unwrap();
    let first = state.message_id;
    let mut triggered = false;
    hold_until(client, state, |s| {
        if !triggered && s.message_id > first + 20 {
            trigger(server);
            triggered = true;
        }
        false
    })
    .expect_err("the reflex ends torque control")
}

#[test]
fn settings_reach_the_robot_and_show_in_its_state() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let mut client = connect(&server);
    client.set_collision_behavior(&thresholds()).unwrap();
    client.set_load(&hand_load()).unwrap();
    let state = client.receive_state(Duration::from_secs(1)).unwrap();
    let state = hold_until(&mut client, state, |s| s.m_load > 0.0).unwrap();
    assert_eq!(state.m_load, 0.705);
    assert_eq!(state.F_x_Cload, hand_load().F_x_Cload);
    assert_eq!(state.I_load, hand_load().I_load);
    client.close().unwrap();
    let log = server.shutdown();
    assert_eq!(log.violations, Vec::<String>::new());
    assert_eq!(log.collision_behavior, Some(thresholds()));
    assert_eq!(log.load, Some(hand_load()));
    assert!(matches!(
        log.tcp_commands.as_slice(),
        [
            RecordedTcpCommand::Connect(..),
            RecordedTcpCommand::SetCollisionBehavior(h, _),
            RecordedTcpCommand::SetLoad(l, _),
        ] if h.size == 428 && l.size == 116
    ));
}

#[test]
fn settings_the_robot_cannot_take_are_refused_with_its_status() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let mut client = connect(&server);
    let mut inverted = thresholds();
    inverted.upper_torque_thresholds_nominal[3] = 5.0;
    let err = client.set_collision_behavior(&inverted).unwrap_err();
    assert!(
        matches!(
            err,
            FciError::SettingRejected {
                command: "SetCollisionBehavior",
                status: SetterStatus::InvalidArgumentRejected,
                ..
            }
        ),
        "{err:?}"
    );
    let heavy = SetLoadRequest {
        m_load: 4.0,
        ..hand_load()
    };
    assert!(matches!(
        client.set_load(&heavy),
        Err(FciError::SettingRejected {
            status: SetterStatus::InvalidArgumentRejected,
            ..
        })
    ));
    // During a motion the robot takes no settings.
    let state = client.start_torque_control().unwrap();
    client.send_torques(state.message_id, &[0.0; 7]).unwrap();
    let err = client.set_load(&hand_load()).unwrap_err();
    assert!(
        matches!(
            err,
            FciError::SettingRejected {
                status: SetterStatus::CommandNotPossibleRejected,
                robot_mode: RobotMode::Move,
                ..
            }
        ),
        "{err:?}"
    );
    client.close().unwrap();
    let log = server.shutdown();
    assert_eq!(log.violations, Vec::<String>::new());
    assert_eq!(log.load, None, "no load was accepted");
    assert!(
        log.setting_refusals[0].contains("upper_torque_thresholds_nominal[3]"),
        "{:?}",
        log.setting_refusals
    );
}

#[test]
fn after_a_reflex_the_robot_moves_again_only_after_recovery() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let mut client = connect(&server);
    let err = run_into_reflex(&mut client, &server, |s| {
        assert!(s.trigger_reflex("cartesian_reflex"));
    });
    assert!(
        matches!(&err, FciError::MotionAborted { status: Some(MoveStatus::ReflexAborted), robot_mode: RobotMode::Reflex, reflex_reasons } if reflex_reasons == &["cartesian_reflex"]),
        "{err:?}"
    );
    let state = client.receive_state(Duration::from_secs(1)).unwrap();
    assert_eq!(state.robot_mode, RobotMode::Reflex);
    assert_eq!(
        state.errors.active_names().collect::<Vec<_>>(),
        ["cartesian_reflex"]
    );
    // Without recovery the robot refuses to move.
    let refused = client.start_torque_control().unwrap_err();
    assert!(
        matches!(
            refused,
            FciError::MoveRejected {
                status: MoveStatus::CommandNotPossibleRejected
            }
        ),
        "{refused:?}"
    );
    client.automatic_error_recovery().unwrap();
    // States sent while the recovery ran may still be queued (the robot passes through
    // AutomaticErrorRecovery, as the real one does): read until it is idle, and nothing else.
    let deadline = std::time::Instant::now() + Duration::from_secs(1);
    let state = loop {
        let state = client.receive_state(Duration::from_secs(1)).unwrap();
        if state.robot_mode == RobotMode::Idle {
            break state;
        }
        assert_eq!(state.robot_mode, RobotMode::AutomaticErrorRecovery);
        assert!(std::time::Instant::now() < deadline, "still recovering after 1 s");
    };
    assert!(!state.errors.any() && !state.reflex_reason.any());
    let state = client.start_torque_control().unwrap();
    client.send_torques(state.message_id, &[0.0; 7]).unwrap();
    client.close().unwrap();
    let log = server.shutdown();
    assert_eq!(log.violations, Vec::<String>::new());
    assert_eq!((log.motions_started, log.error_recoveries), (2, 1));
}

#[test]
fn a_loop_recovers_and_restarts_control_without_blocking() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let mut client = connect(&server);
    run_into_reflex(&mut client, &server, |s| {
        s.trigger_reflex("joint_reflex");
    });
    client.request_error_recovery().unwrap();
    assert!(matches!(
        client.request_error_recovery(),
        Err(FciError::AlreadyPending { .. })
    ));
    let mut modes = Vec::new();
    let mut state = client.receive_state(Duration::from_secs(1)).unwrap();
    loop {
        modes.push(state.robot_mode);
        if let Some(outcome) = client.poll_error_recovery() {
            outcome.unwrap();
            break;
        }
        state = client.receive_state(Duration::from_secs(1)).unwrap();
    }
    assert!(
        modes.contains(&RobotMode::AutomaticErrorRecovery),
        "{modes:?}"
    );
    client.request_torque_control().unwrap();
    assert!(client.is_starting() && !client.is_controlling());
    // States keep coming while the Move takes effect; none of them is under torque control.
    let mut waited = 0;
    let state = loop {
        let state = client.receive_state(Duration::from_secs(1)).unwrap();
        if client.is_controlling() {
            break state;
        }
        assert_ne!(state.robot_mode, RobotMode::Move);
        waited += 1;
        assert!(waited < 1000, "torque control never started");
    };
    assert_eq!(state.robot_mode, RobotMode::Move);
    client.send_torques(state.message_id, &[0.0; 7]).unwrap();
    client.close().unwrap();
    assert_eq!(server.shutdown().violations, Vec::<String>::new());
}

#[test]
fn an_error_only_a_person_can_clear_refuses_recovery_until_they_do() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let mut client = connect(&server);
    run_into_reflex(&mut client, &server, |s| {
        s.trigger_reflex_needing_manual_recovery("joint_position_limits_violation");
    });
    let err = client.automatic_error_recovery().unwrap_err();
    assert!(
        matches!(
            err,
            FciError::ErrorRecoveryRejected {
                status: ErrorRecoveryStatus::ManualErrorRecoveryRequiredRejected,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("by hand"), "{err}");
    server.guide_out_of_error();
    std::thread::sleep(Duration::from_millis(20));
    client.automatic_error_recovery().unwrap();
    client.start_torque_control().unwrap();
    client.close().unwrap();
    assert_eq!(server.shutdown().violations, Vec::<String>::new());
}

#[test]
fn the_user_stop_aborts_control_and_refuses_recovery_while_pressed() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let mut client = connect(&server);
    let err = run_into_reflex(&mut client, &server, |s| s.press_user_stop());
    assert!(
        matches!(
            err,
            FciError::MotionAborted {
                status: Some(MoveStatus::EmergencyAborted),
                robot_mode: RobotMode::UserStopped,
                ..
            }
        ),
        "{err:?}"
    );
    let err = client.automatic_error_recovery().unwrap_err();
    assert!(err.to_string().contains("user stop"), "{err}");
    server.release_user_stop();
    let state = client.receive_state(Duration::from_secs(1)).unwrap();
    hold_until(&mut client, state, |s| s.robot_mode == RobotMode::Idle).unwrap();
    client.automatic_error_recovery().unwrap();
    client.start_torque_control().unwrap();
    client.close().unwrap();
    assert_eq!(server.shutdown().violations, Vec::<String>::new());
}

#[test]
fn commands_that_stop_mid_motion_end_in_the_communication_reflex() {
    let server = FakeFciServer::start(FakeRobotConfig {
        command_loss_reflex: Some(Duration::from_millis(50)),
        ..FakeRobotConfig::default()
    })
    .unwrap();
    let mut client = connect(&server);
    let state = client.start_torque_control().unwrap();
    client.send_torques(state.message_id, &[0.0; 7]).unwrap();
    // The controller stalls.
    std::thread::sleep(Duration::from_millis(200));
    let err = loop {
        match client.receive_state(Duration::from_millis(500)) {
            Ok(s) => client.send_torques(s.message_id, &[0.0; 7]).unwrap_or(()),
            Err(e) => break e,
        }
    };
    assert!(
        matches!(&err, FciError::MotionAborted { robot_mode: RobotMode::Reflex, reflex_reasons, .. } if reflex_reasons == &["communication_constraints_violation"]),
        "{err:?}"
    );
    drop(client);
    server.shutdown();
}

/// A controller killed mid-motion: its socket closes without a StopMove. The next session finds
/// the robot in the communication reflex and must recover before it moves.
#[test]
fn a_client_that_vanishes_mid_motion_leaves_a_reflex_for_the_next_session() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    {
        let mut tcp = TcpStream::connect((Ipv4Addr::LOCALHOST, server.tcp_port())).unwrap();
        let udp = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
        udp.set_read_timeout(Some(Duration::from_secs(1))).unwrap();
        let udp_port = udp.local_addr().unwrap().port();
        tcp.write_all(&encode_message(
            0,
            &ConnectRequest {
                version: 5,
                udp_port,
            },
        ))
        .unwrap();
        tcp.write_all(&encode_message(1, &MoveRequest::TORQUE_CONTROL))
            .unwrap();
        let mut buffer = [0u8; ROBOT_STATE_SIZE];
        let mut command = [0u8; ROBOT_COMMAND_SIZE];
        for _ in 0..100 {
            let (len, robot) = udp.recv_from(&mut buffer).unwrap();
            let state = RobotState::decode(&buffer[..len]).unwrap();
            RobotCommand {
                message_id: state.message_id,
                ..RobotCommand::default()
            }
            .encode(&mut command);
            udp.send_to(&command, robot).unwrap();
        }
        // Dropping both sockets here is what the kernel does for a killed process.
    }
    let mut client = connect(&server);
    let state = client.receive_state(Duration::from_secs(1)).unwrap();
    assert_eq!(state.robot_mode, RobotMode::Reflex);
    assert_eq!(
        state.errors.active_names().collect::<Vec<_>>(),
        ["communication_constraints_violation"]
    );
    assert!(matches!(
        client.start_torque_control(),
        Err(FciError::MoveRejected { .. })
    ));
    client.automatic_error_recovery().unwrap();
    client.start_torque_control().unwrap();
    client.close().unwrap();
    let log = server.shutdown();
    assert_eq!(log.motions_started, 2);
}
