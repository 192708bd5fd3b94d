//! The controller on the Franka backend against the fake FCI server: well-formed traffic, and
//! the fake robot moves to the Cartesian target.

use action_repr::pose_from_isometry;
use arm::backend::{FrankaBackend, FrankaSettings};
use arm::{ArmController, ArmLoop, StepOutcome};
use arm_control::{PandaKinematics, PipelineConfig, Vector7};
use franka_fci::ClientConfig;
use franka_fci::fake_server::{FakeFciServer, FakeRobotConfig};
use station_config::ArmSpec;
use station_ipc::Ipc;
use station_ipc::resources::ScratchDomain;
use station_msgs::{ArmTarget, monotonic_ns};
use station_service::Health;
use station_service::hardware::HardwareConfig;
use std::time::{Duration, Instant};

#[test]
fn the_controller_tracks_a_cartesian_target_on_the_fake_robot_with_well_formed_packets() {
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let domain = ScratchDomain::new("armfci");
    let ipc = Ipc::new("arm_fci_test", &domain.settings).unwrap();
    let mut health = Health::new(&ipc, "arm_fci_test").unwrap();
    let mut settings = FrankaSettings::from_spec(&ArmSpec::default());
    settings.client = ClientConfig {
        tcp_port: server.tcp_port(),
        ..ClientConfig::default()
    };
    let backend = FrankaBackend::connect(&ipc, server.address().ip(), settings).unwrap();
    let hardware = HardwareConfig {
        first_state_timeout: Duration::from_secs(2),
        state_timeout: Duration::from_millis(20),
        ..arm::HARDWARE
    };
    let config = PipelineConfig {
        coriolis: Some(arm_control::PandaDynamics::with_payload(
            &station_config::HAND_PAYLOAD,
        )),
        ..PipelineConfig::default()
    };
    let arm = ArmController::configure(&ipc, config).unwrap();
    let mut controller = ArmLoop::configure(&ipc, backend, arm, hardware)
        .and_then(|arm| arm.activated())
        .unwrap();
    let targets = ipc.publisher(&station_msgs::arm_target()).unwrap();

    let kinematics = PandaKinematics::default();
    let q0 = Vector7::from_column_slice(&FakeRobotConfig::default().initial_q);
    let start = kinematics.tcp_in_base(&q0);
    let mut goal = start;
    goal.translation.x += 0.03;

    let begin = Instant::now();
    let mut next_target = begin;
    let mut commanded = 0;
    while begin.elapsed() < Duration::from_secs(4) {
        if Instant::now() >= next_target {
            let msg = ArmTarget {
                seq: 1,
                stamp_ns: monotonic_ns(),
                ee_target_in_base: pose_from_isometry(&goal),
                ..Default::default()
            };
            targets.send(&msg).unwrap();
            next_target += Duration::from_millis(66);
        }
        if let StepOutcome::Commanded { .. } = controller.step(&mut health).unwrap() {
            commanded += 1;
        }
    }
    drop(controller);
    let log = server.shutdown();
    assert!(
        log.violations.is_empty(),
        "malformed traffic: {:?}",
        log.violations
    );
    assert!(commanded > 2000, "only {commanded} ticks commanded in 4 s");
    let rate = log.command_success_rate();
    // Most states must be answered; how many exactly depends on the scheduler of a loaded
    // 2-core test machine (0.82-0.99 seen), so the wall-clock rate itself is a benchmark figure.
    assert!(rate > 0.5, "command success rate {rate}");
    let end = kinematics.tcp_in_base(&Vector7::from_column_slice(&log.q));
    let error = (end.translation.vector - goal.translation.vector).norm();
    let moved = (end.translation.vector - start.translation.vector).norm();
    assert!(
        moved > 0.02,
        "the fake robot moved only {moved} m toward a 3 cm target"
    );
    assert!(error < 0.01, "still {error} m from the target after 4 s");
}
