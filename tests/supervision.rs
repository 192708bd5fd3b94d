//! Supervision details: hung services, restart policies, and the status commands.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_msgs::SupervisedState;
use station_tests::*;
use std::process::Command;
use std::time::Duration;

const START: Duration = Duration::from_secs(20);

fn state_of(status: &station_msgs::OrchestratorStatus, service: &str) -> Option<SupervisedState> {
    status
        .services()
        .iter()
        .find(|s| s.name.as_str() == service)
        .and_then(|s| SupervisedState::from_code(s.state))
}

#[test]
fn a_hung_service_is_declared_unresponsive_killed_and_restarted() {
    let cam = TestCamera::new("hung", 160, 120, 30.0);
    let station = TestStation::with_station_fields(
        std::slice::from_ref(&cam),
        "heartbeat_timeout_ms = 400\n",
    );
    let orch = station.up();
    let ipc = station.node("test_reader");
    let status = wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    let pid = service_pid(&status, &cam.service()).unwrap();
    // A stopped process is alive to waitpid but sends no heartbeat.
    kill(Pid::from_raw(pid as i32), Signal::SIGSTOP).unwrap();
    let restarted = wait_status(&ipc, Duration::from_secs(10), |s| {
        all_ready(s) && service_pid(s, &cam.service()).is_some_and(|p| p != pid)
    })
    .unwrap_or_else(|| panic!("not restarted:\n{}", orch.log()));
    let svc = restarted
        .services()
        .iter()
        .find(|s| s.name.as_str() == cam.service())
        .unwrap();
    assert_eq!(svc.restarts, 1);
    assert!(orch.log().contains("no heartbeat for"), "{}", orch.log());
    // The hung process was killed, not left behind.
    assert!(
        kill(Pid::from_raw(pid as i32), None).is_err(),
        "hung pid {pid} still exists"
    );
}

#[test]
fn on_failure_does_not_restart_a_clean_exit_and_never_does_not_restart_a_crash() {
    let mut clean = TestCamera::new("clean", 160, 120, 30.0);
    clean.restart = "on-failure";
    let mut crash = TestCamera::new("crash", 160, 120, 30.0);
    crash.restart = "never";
    let station = TestStation::new(&[clean.clone(), crash.clone()]);
    let orch = station.up();
    let ipc = station.node("test_reader");
    let status = wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    kill(
        Pid::from_raw(service_pid(&status, &clean.service()).unwrap() as i32),
        Signal::SIGTERM,
    )
    .unwrap();
    kill(
        Pid::from_raw(service_pid(&status, &crash.service()).unwrap() as i32),
        Signal::SIGKILL,
    )
    .unwrap();
    let after = wait_status(&ipc, Duration::from_secs(10), |s| {
        state_of(s, &clean.service()) == Some(SupervisedState::Stopped)
            && state_of(s, &crash.service()) == Some(SupervisedState::Failed)
    })
    .unwrap_or_else(|| panic!("{}", orch.log()));
    std::thread::sleep(Duration::from_millis(500));
    let later = wait_status(&ipc, Duration::from_secs(2), |_| true).unwrap();
    for s in later.services() {
        assert_eq!(s.restarts, 0, "{} was restarted", s.name);
        assert_eq!(s.pid, 0);
    }
    assert_eq!(
        after
            .services()
            .iter()
            .find(|s| s.name.as_str() == clean.service())
            .unwrap()
            .last_error
            .as_str(),
        "exited cleanly"
    );
}

#[test]
fn the_restart_cap_stops_a_service_that_keeps_dying() {
    let cam = TestCamera::new("flaky", 160, 120, 30.0);
    let station = TestStation::new(std::slice::from_ref(&cam));
    // At most two restarts in a row.
    let text = std::fs::read_to_string(&station.file)
        .unwrap()
        .replace("max_restarts = 20", "max_restarts = 2");
    std::fs::write(&station.file, text).unwrap();
    let orch = station.up();
    let ipc = station.node("test_reader");
    let mut last_pid = 0;
    for round in 0..3 {
        let status = wait_status(&ipc, START, |s| {
            all_ready(s) && service_pid(s, &cam.service()).is_some_and(|p| p != last_pid)
        })
        .unwrap_or_else(|| panic!("round {round}:\n{}", orch.log()));
        last_pid = service_pid(&status, &cam.service()).unwrap();
        kill(Pid::from_raw(last_pid as i32), Signal::SIGKILL).unwrap();
    }
    let failed = wait_status(&ipc, Duration::from_secs(10), |s| {
        state_of(s, &cam.service()) == Some(SupervisedState::Failed)
    })
    .unwrap_or_else(|| panic!("{}", orch.log()));
    let svc = &failed.services()[0];
    assert_eq!(svc.restarts, 2);
    assert!(
        svc.last_error.as_str().contains("gave up after 2 restarts"),
        "{}",
        svc.last_error
    );
    assert!(svc.last_error_age_ns > 0, "the error's age is known");
}

#[test]
fn status_prints_every_service_and_topics_shows_rates_and_ages() {
    let cams = [
        TestCamera::new("left", 160, 120, 30.0),
        TestCamera::new("right", 160, 120, 15.0),
    ];
    let station = TestStation::new(&cams);
    let orch = station.up();
    {
        let ipc = station.node("test_reader");
        wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    }
    let out = Command::new(bin("orchestrator"))
        .arg("status")
        .arg(&station.file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8_lossy(&out.stdout);
    for header in [
        "SERVICE",
        "PID",
        "STATE",
        "UPTIME",
        "RESTARTS",
        "RATE Hz",
        "LAT p50",
        "MISSES",
        "SHM",
        "LAST ERROR",
    ] {
        assert!(table.contains(header), "{header} missing:\n{table}");
    }
    for cam in &cams {
        let line = table
            .lines()
            .find(|l| l.starts_with(&cam.service()))
            .unwrap_or_else(|| panic!("{table}"));
        assert!(line.contains("ready"), "{line}");
    }

    let out = Command::new(bin("orchestrator"))
        .args(["status", "--topics", "--window", "1.5"])
        .arg(&station.file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8_lossy(&out.stdout);
    for cam in &cams {
        let topic = format!("camera/{}/frame/v1", cam.name);
        let line = table
            .lines()
            .find(|l| l.starts_with(&topic))
            .unwrap_or_else(|| panic!("{topic} missing:\n{table}"));
        let rate: f64 = line.split_whitespace().nth(2).unwrap().parse().unwrap();
        assert!((rate - cam.rate_hz).abs() < cam.rate_hz * 0.25, "{line}");
    }
    assert!(table.contains("health/camera_left/v2"), "{table}");
}

#[test]
fn status_without_a_running_orchestrator_says_so() {
    let station = TestStation::new(&[TestCamera::new("idle", 160, 120, 30.0)]);
    let out = Command::new(bin("orchestrator"))
        .arg("status")
        .arg(&station.file)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no orchestrator is running station"), "{err}");
    assert!(
        station.shm_files().is_empty(),
        "status left files: {:?}",
        station.shm_files()
    );
}

/// A non-critical service that fails before its first ready (a camera not plugged in) does not
/// stop the station: it goes through its restart policy, the other services come up, and its
/// error is in the status.
#[test]
fn a_service_failing_before_its_first_ready_is_restarted_and_the_station_stays_up() {
    let cam = TestCamera::new("good", 160, 120, 30.0);
    let station = TestStation::new(std::slice::from_ref(&cam));
    let mut text = std::fs::read_to_string(&station.file).unwrap();
    text += "\n[[service]]\nname = \"camera_unplugged\"\nbinary = \"camera\"\ncritical = false\n\
             restart = { policy = \"on-failure\", backoff_initial_ms = 20, backoff_max_ms = 100, max_restarts = 2 }\n\
             [service.camera]\nname = \"unplugged\"\nsource = \"v4l2\"\ndevice = \"/dev/video99\"\n\
             width = 640\nheight = 480\nrate_hz = 30\npixel_format = \"rgb8\"\n";
    std::fs::write(&station.file, text).unwrap();
    let mut orch = station.up();
    let ipc = station.node("test_reader");
    let status = wait_status(&ipc, START, |s| {
        state_of(s, &cam.service()) == Some(SupervisedState::Ready)
            && state_of(s, "camera_unplugged") == Some(SupervisedState::Failed)
    })
    .unwrap_or_else(|| panic!("{}", orch.log()));
    let failed = status
        .services()
        .iter()
        .find(|s| s.name.as_str() == "camera_unplugged")
        .unwrap();
    assert_eq!(failed.restarts, 2, "{}", orch.log());
    assert!(
        failed
            .last_error
            .as_str()
            .contains("gave up after 2 restarts"),
        "{}",
        failed.last_error
    );
    assert!(
        orch.child.try_wait().unwrap().is_none(),
        "the station stopped:\n{}",
        orch.log()
    );
    assert!(orch.log().contains("/dev/video99"), "{}", orch.log());
}
