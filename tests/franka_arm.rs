//! The arm service on its `franka` backend under the real orchestrator, against the fake Panda in
//! this test process: the station file points the arm at it (`robot_ip = "127.0.0.1"`, `fci_port`
//! the fake's port). A reflex shows as `braked` in `arm/state` and in `orchestrator status`; the
//! operator's `station-cmd arm-recover` brings the arm back under torque control.

use franka_fci::fake_server::{FakeFciServer, FakeRobotConfig, RecordedTcpCommand};
use franka_fci::wire::RobotMode;
use station_msgs::ControlMode;
use station_tests::*;
use std::time::{Duration, Instant};

const START: Duration = Duration::from_secs(60);

/// A station of one franka arm at `server`.
fn franka_station(server: &FakeFciServer) -> TestStation {
    let station = TestStation::new(&[]);
    let mut text = std::fs::read_to_string(&station.file).unwrap();
    text += &format!(
        "\n[[service]]\nname = \"arm\"\nbinary = \"arm\"\ncritical = true\n\
         restart = {{ policy = \"never\", max_restarts = 0 }}\n\
         [service.arm]\nbackend = \"franka\"\nrobot_ip = \"127.0.0.1\"\nfci_port = {}\n\
         error_recovery = \"manual\"\n",
        server.tcp_port()
    );
    std::fs::write(&station.file, text).unwrap();
    station
}

/// The newest `arm/state` mode, once it is `mode` (within `timeout`).
fn wait_arm_mode(ipc: &station_ipc::Ipc, mode: ControlMode, timeout: Duration) -> bool {
    let states = ipc.subscriber(&station_msgs::arm_state()).unwrap();
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(s) = states.latest().unwrap()
            && s.mode == mode as u32
        {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

#[test]
fn a_reflex_brakes_the_arm_until_the_operator_recovers_it() {
    for b in ["arm", "station-cmd", "orchestrator"] {
        let _ = bin(b);
    }
    let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
    let station = franka_station(&server);
    let mut orch = station.up();
    let ipc = station.node("franka_arm_test");
    wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    // No targets: the controller holds where the robot stands, under torque control.
    assert!(
        wait_arm_mode(&ipc, ControlMode::Hold, Duration::from_secs(5)),
        "{}",
        orch.log()
    );
    let log = server.log();
    assert!(log.collision_behavior.is_some() && log.load.is_some());
    assert_eq!(
        log.load.unwrap().m_load,
        station_config::HAND_PAYLOAD.mass_kg
    );

    assert!(server.trigger_reflex("joint_reflex"));
    assert!(wait_arm_mode(
        &ipc,
        ControlMode::Braked,
        Duration::from_secs(5)
    ));
    let error = wait_last_error(
        &ipc,
        "arm",
        "braked: reflex joint_reflex",
        Duration::from_secs(5),
    )
    .unwrap_or_else(|| panic!("no reflex in orchestrator status\n{}", orch.log()));
    assert!(error.contains("station-cmd arm-recover"), "{error}");
    // The arm stays up and ready: braked is a state of the robot, not a failure of the service.
    assert!(wait_status(&ipc, Duration::from_secs(1), all_ready).is_some());
    assert_eq!(server.log().robot_mode, RobotMode::Reflex);

    let out = station_cmd(&station, &["arm-recover"]);
    let text = output_text(&out);
    assert!(text.contains("recovered"), "{text}");
    assert!(wait_arm_mode(
        &ipc,
        ControlMode::Hold,
        Duration::from_secs(5)
    ));
    let log = server.log();
    assert_eq!((log.error_recoveries, log.motions_started), (1, 2));
    assert_eq!(log.robot_mode, RobotMode::Move);
    assert!(
        log.tcp_commands
            .iter()
            .any(|c| matches!(c, RecordedTcpCommand::AutomaticErrorRecovery(_)))
    );
    // Not braked: nothing to recover, and nothing sent.
    let again = station_cmd(&station, &["arm-recover"]);
    assert!(output_text(&again).contains("nothing to recover"));

    orch.terminate();
    let log = server.shutdown();
    assert_eq!(log.violations, Vec::<String>::new());
    assert_eq!(log.error_recoveries, 1);
}
