//! FciClient against the fake robot on loopback.

use std::net::{IpAddr, Ipv4Addr, TcpListener};
use std::time::{Duration, Instant};

use franka_fci::fake_server::{FakeFciServer, FakeRobotConfig, RecordedTcpCommand};
use franka_fci::wire::{MoveRequest, MoveStatus, RobotMode};
use franka_fci::{ClientConfig, FciClient, FciError};

const LOOPBACK: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);

fn config_for(server: &FakeFciServer) -> ClientConfig {
    ClientConfig {
        tcp_port: server.tcp_port(),
        connect_timeout: Duration::from_secs(2),
        response_timeout: Duration::from_secs(2),
    }
}

fn start_server() -> FakeFciServer {
    FakeFciServer::start(FakeRobotConfig::default()).expect("fake server starts")
}

#[test]
fn connect_sends_version_5_and_our_udp_port() {
    let server = start_server();
    let client = FciClient::connect(LOOPBACK, config_for(&server)).unwrap();
    assert_eq!(client.robot_version(), 5);
    let udp_port = client.udp_port();
    client.close().unwrap();
    let log = server.shutdown();
    assert_eq!(log.violations, Vec::<String>::new());
    match log.tcp_commands.as_slice() {
        [RecordedTcpCommand::Connect(header, request)] => {
            assert_eq!(header.size, 16);
            assert_eq!(request.version, 5);
            assert_eq!(request.udp_port, udp_port);
        }
        other => panic!("expected one Connect, saw {other:?}"),
    }
    assert!(log.states_sent > 0, "state streaming starts after Connect");
}

#[test]
fn version_mismatch_is_refused_with_a_clear_error() {
    let server = FakeFciServer::start(FakeRobotConfig {
        protocol_version: 4,
        ..FakeRobotConfig::default()
    })
    .unwrap();
    let err = FciClient::connect(LOOPBACK, config_for(&server))
        .err()
        .expect("connect must fail");
    assert!(
        matches!(
            err,
            FciError::VersionMismatch {
                library: 5,
                robot: 4
            }
        ),
        "{err:?}"
    );
    let text = err.to_string();
    assert!(text.contains("v5") && text.contains("v4"), "{text}");
    let log = server.shutdown();
    assert_eq!(
        log.states_sent, 0,
        "no state stream after a refused Connect"
    );
}

#[test]
fn nothing_listening_is_connect_refused() {
    let port = TcpListener::bind((Ipv4Addr::LOCALHOST, 0))
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let config = ClientConfig {
        tcp_port: port,
        ..ClientConfig::default()
    };
    let err = FciClient::connect(LOOPBACK, config).err().expect("refused");
    assert!(matches!(err, FciError::ConnectRefused { .. }), "{err:?}");
}

#[test]
fn torques_need_a_running_controller_and_finite_values() {
    let server = start_server();
    let mut client = FciClient::connect(LOOPBACK, config_for(&server)).unwrap();
    let state = client.receive_state(Duration::from_secs(1)).unwrap();
    assert!(matches!(
        client.send_torques(state.message_id, &[0.0; 7]),
        Err(FciError::NotControlling)
    ));
    let state = client.start_torque_control().unwrap();
    let mut tau = [0.0; 7];
    tau[3] = f64::NAN;
    assert!(matches!(
        client.send_torques(state.message_id, &tau),
        Err(FciError::NonFiniteTorque { joint: 3, .. })
    ));
    assert!(matches!(
        client.start_torque_control(),
        Err(FciError::AlreadyControlling)
    ));
    client.close().unwrap();
    let log = server.shutdown();
    assert_eq!(log.violations, Vec::<String>::new());
}

#[test]
fn two_seconds_of_pd_torque_control_converge_on_the_target() {
    let robot = FakeRobotConfig::default();
    let inertia = robot.arm.inertia;
    let start_q = robot.initial_q;
    let offsets = [0.2, -0.2, 0.2, 0.2, -0.2, 0.2, 0.2];
    let target: [f64; 7] = std::array::from_fn(|j| start_q[j] + offsets[j]);
    let server = FakeFciServer::start(robot).unwrap();
    let mut client = FciClient::connect(LOOPBACK, config_for(&server)).unwrap();

    let kp = 40.0;
    let kd: [f64; 7] = std::array::from_fn(|j| 2.0 * (kp * inertia[j]).sqrt());
    let mut state = client.start_torque_control().unwrap();
    let end = Instant::now() + Duration::from_secs(2);
    let mut ticks = 0u64;
    let mut first_id = None;
    loop {
        let tau: [f64; 7] =
            std::array::from_fn(|j| kp * (target[j] - state.q[j]) - kd[j] * state.dq[j]);
        client.send_torques(state.message_id, &tau).unwrap();
        first_id.get_or_insert(state.message_id);
        ticks += 1;
        if Instant::now() >= end {
            break;
        }
        state = client.receive_state(Duration::from_millis(100)).unwrap();
    }
    let last_seen_q = state.q;
    let reported_rate = state.control_command_success_rate;
    client.close().unwrap();
    let log = server.shutdown();

    let rate = log.command_success_rate();
    println!(
        "ticks {ticks}, states in motion {}, answered {}, late {}, success rate {rate:.4} \
         (robot-reported last 100: {reported_rate:.3})",
        log.motion_states_sent, log.commands_answering_new_state, log.late_commands
    );
    assert_eq!(log.violations, Vec::<String>::new());
    // Most states must be answered; how many exactly depends on the scheduler of a loaded
    // 2-core test machine (0.82-0.99 seen), so the wall-clock rate itself is a benchmark figure.
    assert!(rate > 0.5, "command success rate {rate}");
    // The loop keeps the session running: like the success rate above, the tick count on a
    // loaded 2-core machine is a benchmark figure (1432 of 2000 seen with the fake's fuller
    // session), so the test asks only that most ticks happened.
    assert!(
        ticks > 1000,
        "about 2000 ticks expected in 2 s, got {ticks}"
    );
    assert_eq!((log.motions_started, log.motions_finished), (1, 1));
    match log.tcp_commands.as_slice() {
        [
            RecordedTcpCommand::Connect(..),
            RecordedTcpCommand::Move(header, request),
        ] => {
            assert_eq!(*request, MoveRequest::TORQUE_CONTROL);
            assert_eq!(header.size, 68);
        }
        other => panic!("expected Connect then Move, saw {other:?}"),
    }
    // Every command echoed a state id, in order, and the last one finished the motion.
    let ids: Vec<u64> = log.torque_commands.iter().map(|c| c.message_id).collect();
    assert!(ids.windows(2).all(|w| w[0] < w[1]));
    assert_eq!(ids.first().copied(), first_id);
    assert!(
        log.torque_commands
            .iter()
            .all(|c| c.message_id <= c.latest_state_id)
    );
    assert!(
        log.torque_commands
            .last()
            .unwrap()
            .motion_generation_finished
    );
    for j in 0..7 {
        assert!(
            (log.q[j] - target[j]).abs() < 0.01,
            "joint {j}: fake robot at {} target {}",
            log.q[j],
            target[j]
        );
        // The client saw the simulated state, not something else.
        assert!(
            (last_seen_q[j] - log.q[j]).abs() < 0.01,
            "joint {j} client vs server"
        );
    }
}

#[test]
fn a_reflex_ends_control_with_the_reason() {
    let server = start_server();
    let mut client = FciClient::connect(LOOPBACK, config_for(&server)).unwrap();
    let mut state = client.start_torque_control().unwrap();
    let mut reflex_sent = false;
    let err = loop {
        if let Err(e) = client.send_torques(state.message_id, &[0.0; 7]) {
            break e;
        }
        if !reflex_sent && state.message_id > 50 {
            assert!(server.trigger_reflex("joint_reflex"));
            reflex_sent = true;
        }
        match client.receive_state(Duration::from_millis(500)) {
            Ok(next) => state = next,
            Err(e) => break e,
        }
    };
    match &err {
        FciError::MotionAborted {
            status,
            robot_mode,
            reflex_reasons,
        } => {
            assert_eq!(*status, Some(MoveStatus::ReflexAborted));
            assert_eq!(*robot_mode, RobotMode::Reflex);
            assert_eq!(reflex_reasons, &vec!["joint_reflex"]);
        }
        other => panic!("expected MotionAborted, got {other:?}"),
    }
    assert!(!client.is_controlling());
    assert!(!server.trigger_reflex("no_such_flag"));
    drop(client);
    assert_eq!(server.shutdown().violations, Vec::<String>::new());
}

#[test]
fn cancel_sends_stop_move() {
    let server = start_server();
    let mut client = FciClient::connect(LOOPBACK, config_for(&server)).unwrap();
    let state = client.start_torque_control().unwrap();
    client.send_torques(state.message_id, &[0.1; 7]).unwrap();
    client.cancel().unwrap();
    assert!(!client.is_controlling());
    let state = client.receive_state(Duration::from_secs(1)).unwrap();
    assert_eq!(state.robot_mode, RobotMode::Idle);
    client.close().unwrap();
    let log = server.shutdown();
    assert_eq!(log.violations, Vec::<String>::new());
    assert_eq!(log.motions_stopped, 1);
    assert!(
        matches!(log.tcp_commands.last(), Some(RecordedTcpCommand::StopMove(h)) if h.size == 12)
    );
}
