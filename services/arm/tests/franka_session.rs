//! The arm controller's FCI session against the fake robot, from station-file settings: what it
//! tells the robot at start, how a reflex shows in `arm/state` and the heartbeat, and when it
//! recovers (the operator's request; once at start with `error_recovery = "on_start"`; never by
//! itself during a run), including a restarted controller that moves again.

use action_repr::pose_from_isometry;
use arm::backend::{FrankaBackend, FrankaSession, FrankaSettings};
use arm::{ArmController, ArmLoop, StepOutcome};
use arm_control::{PandaDynamics, PandaKinematics, PipelineConfig, Vector7};
use franka_fci::fake_server::{FakeFciServer, FakeRobotConfig, RecordedTcpCommand};
use franka_fci::wire::{RobotMode, SetCollisionBehaviorRequest, SetLoadRequest};
use franka_fci::{ClientConfig, FciClient};
use station_config::{ArmSpec, Station};
use station_ipc::resources::ScratchDomain;
use station_ipc::{Ipc, Publisher, Subscriber};
use station_msgs::{
    ArmRequest, ArmRequestKind, ArmState, ArmTarget, ControlMode, Heartbeat, monotonic_ns,
};
use station_service::Health;
use station_service::hardware::HardwareConfig;
use std::net::{IpAddr, Ipv4Addr};
use std::path::PathBuf;
use std::time::{Duration, Instant};

const LOOPBACK: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);

/// `[service.arm]` of a franka arm at the fake robot, with `extra` lines and tables after it, read
/// by the station file's own parser.
fn spec_from_station(server: &FakeFciServer, extra: &str) -> ArmSpec {
    let dir = std::env::temp_dir().join(format!(
        "arm-franka-session-{}-{}",
        std::process::id(),
        server.tcp_port()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("iceoryx2.toml"), "").unwrap();
    let file = dir.join("station.toml");
    let text = format!(
        "[station]\nname = \"t\"\niceoryx2_config = \"iceoryx2.toml\"\n\
         [[service]]\nname = \"arm\"\nbinary = \"arm\"\n\
         [service.arm]\nbackend = \"franka\"\nrobot_ip = \"127.0.0.1\"\nfci_port = {}\n{extra}",
        server.tcp_port()
    );
    std::fs::write(&file, text).unwrap();
    let bin_dir = PathBuf::from(env!("CARGO_BIN_EXE_arm"))
        .parent()
        .unwrap()
        .to_path_buf();
    let station = Station::load(&file, &[bin_dir]).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    station.service("arm").unwrap().arm.clone().unwrap()
}

fn settings(spec: &ArmSpec) -> FrankaSettings {
    let mut settings = FrankaSettings::from_spec(spec);
    settings.client.connect_timeout = Duration::from_secs(2);
    settings.client.response_timeout = Duration::from_secs(2);
    settings
}

/// One arm controller process, in its own scratch domain, and the test's ends of its topics.
struct Arm {
    _domain: ScratchDomain,
    health: Health,
    arm: ArmLoop<FrankaBackend>,
    targets: Publisher<ArmTarget>,
    requests: Publisher<ArmRequest>,
    states: Subscriber<ArmState>,
    beats: Subscriber<Heartbeat>,
    target_seq: u64,
}

impl Arm {
    fn start(tag: &str, spec: &ArmSpec) -> Arm {
        let domain = ScratchDomain::new(tag);
        let ipc = Ipc::new(tag, &domain.settings).unwrap();
        let health = Health::new(&ipc, tag).unwrap();
        let backend = FrankaBackend::connect(&ipc, LOOPBACK, settings(spec)).unwrap();
        let hardware = HardwareConfig {
            first_state_timeout: Duration::from_secs(2),
            state_timeout: Duration::from_millis(20),
            ..arm::HARDWARE
        };
        let config = PipelineConfig {
            coriolis: Some(PandaDynamics::with_payload(&spec.load)),
            ..PipelineConfig::default()
        };
        let controller = ArmController::configure(&ipc, config).unwrap();
        let arm = ArmLoop::configure(&ipc, backend, controller, hardware)
            .and_then(|arm| arm.activated())
            .unwrap();
        Arm {
            targets: ipc.publisher(&station_msgs::arm_target()).unwrap(),
            requests: ipc.publisher(&station_msgs::arm_request()).unwrap(),
            states: ipc.subscriber(&station_msgs::arm_state()).unwrap(),
            beats: ipc.subscriber(&station_msgs::heartbeat(tag)).unwrap(),
            _domain: domain,
            health,
            arm,
            target_seq: 0,
        }
    }

    fn session(&self) -> FrankaSession {
        self.arm.backend().session()
    }

    /// Runs the loop for `duration` (sending `goal`, if any, at 15 Hz); the modes it commanded.
    fn run(&mut self, duration: Duration, goal: Option<&ArmTarget>) -> Vec<ControlMode> {
        let end = Instant::now() + duration;
        let mut next_target = Instant::now();
        let mut modes = Vec::new();
        while Instant::now() < end {
            if let Some(goal) = goal
                && Instant::now() >= next_target
            {
                self.target_seq += 1;
                let msg = ArmTarget {
                    seq: self.target_seq,
                    stamp_ns: monotonic_ns(),
                    ..*goal
                };
                self.targets.send(&msg).unwrap();
                next_target += Duration::from_millis(66);
            }
            if let StepOutcome::Commanded { mode } = self.arm.step(&mut self.health).unwrap()
                && modes.last() != Some(&mode)
            {
                modes.push(mode);
            }
        }
        modes
    }

    /// Runs until `done` holds (at most 3 s).
    fn run_until(&mut self, mut done: impl FnMut(&Arm) -> bool) {
        let end = Instant::now() + Duration::from_secs(3);
        while !done(self) {
            assert!(
                Instant::now() < end,
                "not reached within 3 s ({:?})",
                self.session()
            );
            self.arm.step(&mut self.health).unwrap();
        }
    }

    fn ask_to_recover(&self, request_id: u64) {
        let request = ArmRequest {
            seq: request_id,
            stamp_ns: monotonic_ns(),
            request_id,
            kind: ArmRequestKind::RecoverFromReflex as u32,
            _pad: 0,
        };
        self.requests.send(&request).unwrap();
    }

    fn latest_state(&self) -> ArmState {
        *self.states.latest().unwrap().expect("an arm/state")
    }

    /// The newest heartbeat's last error, after a heartbeat period.
    fn last_error(&mut self) -> String {
        self.run(Duration::from_millis(150), None);
        let beat = self.beats.latest().unwrap().expect("a heartbeat");
        beat.last_error.as_str().to_string()
    }
}

/// A target `dx` metres along x from where the fake robot starts.
fn goal(dx: f64) -> ArmTarget {
    let q0 = Vector7::from_column_slice(&FakeRobotConfig::default().initial_q);
    let mut pose = PandaKinematics::default().tcp_in_base(&q0);
    pose.translation.x += dx;
    ArmTarget {
        ee_target_in_base: pose_from_isometry(&pose),
        ..Default::default()
    }
}

fn tcp_x(q: &[f64; 7]) -> f64 {
    PandaKinematics::default()
        .tcp_in_base(&Vector7::from_column_slice(q))
        .translation
        .x
}

/// A robot left in a reflex by an earlier session (its controller stopped by a reflex).
fn robot_in_reflex(server: &FakeFciServer) {
    let config = ClientConfig {
        tcp_port: server.tcp_port(),
        ..ClientConfig::default()
    };
    let mut client = FciClient::connect(LOOPBACK, config).unwrap();
    let mut state = client.start_torque_control().unwrap();
    assert!(server.trigger_reflex("joint_reflex"));
    while client.send_torques(state.message_id, &[0.0; 7]).is_ok() {
        match client.receive_state(Duration::from_millis(500)) {
            Ok(next) => state = next,
            Err(_) => break,
        }
    }
    assert!(!client.is_controlling());
}

fn count(
    log: &franka_fci::fake_server::FakeServerLog,
    what: fn(&RecordedTcpCommand) -> bool,
) -> usize {
    log.tcp_commands.iter().filter(|c| what(c)).count()
}

#[test]
fn the_station_files_collision_thresholds_and_load_are_sent_before_the_move() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let spec = spec_from_station(
        &server,
        "[service.arm.collision]\ncollision_torque_nm = [30, 30, 28, 28, 26, 24, 22]\n\
         collision_force = [30, 30, 30, 35, 35, 35]\n\
         [service.arm.load]\nmass_kg = 0.9\ncom_in_flange_m = [0.01, 0.0, 0.08]\n\
         inertia_kg_m2 = [0.003, 0.003, 0.001, 0.0001, 0.0, 0.0]\n",
    );
    let mut arm = Arm::start("fcisettings", &spec);
    assert_eq!(arm.session(), FrankaSession::Controlling);
    arm.run(Duration::from_millis(200), Some(&goal(0.0)));
    drop(arm);
    let log = server.shutdown();
    assert_eq!(log.violations, Vec::<String>::new());
    let kinds: Vec<&str> = log
        .tcp_commands
        .iter()
        .map(|c| match c {
            RecordedTcpCommand::Connect(..) => "Connect",
            RecordedTcpCommand::SetCollisionBehavior(..) => "SetCollisionBehavior",
            RecordedTcpCommand::SetLoad(..) => "SetLoad",
            RecordedTcpCommand::Move(..) => "Move",
            RecordedTcpCommand::StopMove(..) => "StopMove",
            other => panic!("unexpected {other:?}"),
        })
        .collect();
    assert_eq!(
        kinds,
        [
            "Connect",
            "SetCollisionBehavior",
            "SetLoad",
            "Move",
            "StopMove"
        ]
    );
    let defaults = station_config::CollisionThresholds::FRANKA_ROS;
    assert_eq!(
        log.collision_behavior,
        Some(SetCollisionBehaviorRequest::uniform(
            defaults.contact_torque_nm,
            [30.0, 30.0, 28.0, 28.0, 26.0, 24.0, 22.0],
            defaults.contact_force,
            [30.0, 30.0, 30.0, 35.0, 35.0, 35.0],
        ))
    );
    assert_eq!(
        log.load,
        Some(SetLoadRequest {
            m_load: 0.9,
            F_x_Cload: [0.01, 0.0, 0.08],
            // Column-major 3x3, as libfranka sends it.
            I_load: [0.003, 0.0001, 0.0, 0.0001, 0.003, 0.0, 0.0, 0.0, 0.001],
        })
    );
}

#[test]
fn a_reflex_is_braked_in_the_arm_state_and_named_in_its_status_and_waits_for_the_operator() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let spec = spec_from_station(&server, "");
    let mut arm = Arm::start("fcireflex", &spec);
    arm.run(Duration::from_millis(300), Some(&goal(0.0)));
    assert_eq!(arm.latest_state().mode, ControlMode::Tracking as u32);
    assert!(server.trigger_reflex("joint_reflex"));
    arm.run_until(|a| a.session() == FrankaSession::Braked);
    let error = arm.last_error();
    assert_eq!(arm.latest_state().mode, ControlMode::Braked as u32);
    assert!(
        error.contains("braked: reflex joint_reflex") && error.contains("station-cmd arm-recover"),
        "{error}"
    );
    // Never by itself: a second of targets later the robot is still stopped.
    let modes = arm.run(Duration::from_secs(1), Some(&goal(0.03)));
    assert_eq!(modes, [ControlMode::Braked]);
    assert_eq!(server.log().robot_mode, RobotMode::Reflex);
    assert_eq!(server.log().error_recoveries, 0);

    // The operator's request: recovered, settings again, torque control again, moving again.
    arm.ask_to_recover(7);
    arm.ask_to_recover(7); // a resend of the same request is handled once
    arm.run_until(|a| a.session() == FrankaSession::Controlling);
    let x0 = tcp_x(&server.log().q);
    arm.run(Duration::from_secs(3), Some(&goal(0.03)));
    let moved = tcp_x(&server.log().q) - x0;
    assert!(moved > 0.02, "moved only {moved} m after recovery");
    drop(arm);
    let log = server.shutdown();
    assert_eq!(log.violations, Vec::<String>::new());
    assert_eq!((log.error_recoveries, log.motions_started), (1, 2));
    assert_eq!(
        count(&log, |c| matches!(
            c,
            RecordedTcpCommand::AutomaticErrorRecovery(_)
        )),
        1
    );
    assert_eq!(
        count(&log, |c| matches!(c, RecordedTcpCommand::SetLoad(..))),
        2
    );
}

#[test]
fn manual_recovery_leaves_a_controller_started_on_a_reflex_braked_until_asked() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    robot_in_reflex(&server);
    let spec = spec_from_station(&server, "error_recovery = \"manual\"\n");
    let mut arm = Arm::start("fcimanual", &spec);
    assert_eq!(arm.session(), FrankaSession::Braked);
    let modes = arm.run(Duration::from_millis(500), Some(&goal(0.03)));
    assert_eq!(modes, [ControlMode::Braked]);
    let error = arm.last_error();
    assert!(
        error.contains("braked at start: robot Reflex (joint_reflex)")
            && error.contains("\"manual\""),
        "{error}"
    );
    assert_eq!(server.log().motions_started, 1, "no Move without recovery");
    arm.ask_to_recover(1);
    arm.run_until(|a| a.session() == FrankaSession::Controlling);
    assert_eq!(server.log().error_recoveries, 1);
    drop(arm);
    assert_eq!(server.shutdown().violations, Vec::<String>::new());
}

/// A controller that dies mid-motion leaves the communication reflex; with `on_start` the
/// restarted one recovers once and moves, and still waits for the operator after a later reflex.
#[test]
fn on_start_lets_a_restarted_controller_move_again_and_only_once() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let spec = spec_from_station(&server, "error_recovery = \"on_start\"\n");
    let mut first = Arm::start("fcirestart1", &spec);
    first.run(Duration::from_millis(200), Some(&goal(0.0)));
    // Killed: no StopMove, its sockets never closed by it; the robot sees its client replaced.
    std::mem::forget(first);
    let mut second = Arm::start("fcirestart2", &spec);
    assert_eq!(second.session(), FrankaSession::Controlling);
    let log = server.log();
    assert_eq!(
        log.error_recoveries, 1,
        "recovered the vanished client's reflex"
    );
    let x0 = tcp_x(&log.q);
    second.run(Duration::from_secs(3), Some(&goal(0.03)));
    let moved = tcp_x(&server.log().q) - x0;
    assert!(
        moved > 0.02,
        "the restarted controller moved only {moved} m"
    );

    assert!(server.trigger_reflex("cartesian_reflex"));
    second.run_until(|a| a.session() == FrankaSession::Braked);
    second.run(Duration::from_millis(500), Some(&goal(0.0)));
    assert_eq!(second.session(), FrankaSession::Braked);
    assert_eq!(
        server.log().error_recoveries,
        1,
        "on_start recovers at start only"
    );
    drop(second);
    server.shutdown();
}

#[test]
fn a_refused_recovery_is_named_and_the_arm_stays_braked() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let spec = spec_from_station(&server, "");
    let mut arm = Arm::start("fcirefused", &spec);
    arm.run(Duration::from_millis(200), Some(&goal(0.0)));
    assert!(server.trigger_reflex_needing_manual_recovery("joint_position_limits_violation"));
    arm.run_until(|a| a.session() == FrankaSession::Braked);
    arm.ask_to_recover(1);
    arm.run(Duration::from_millis(300), None);
    assert_eq!(arm.session(), FrankaSession::Braked);
    let error = arm.last_error();
    assert!(
        error.contains("recovery refused, ManualErrorRecoveryRequiredRejected")
            && error.contains("by hand"),
        "{error}"
    );
    assert_eq!(arm.latest_state().mode, ControlMode::Braked as u32);
    server.guide_out_of_error();
    arm.run(Duration::from_millis(20), None);
    arm.ask_to_recover(2);
    arm.run_until(|a| a.session() == FrankaSession::Controlling);
    drop(arm);
    assert_eq!(server.shutdown().violations, Vec::<String>::new());
}
