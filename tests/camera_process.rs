//! A camera process on its own, without the orchestrator: its one shutdown path.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_tests::*;
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn sigterm_ends_a_service_cleanly_and_leaves_no_dead_node() {
    let cam = TestCamera::new("solo", 160, 120, 30.0);
    let station = TestStation::new(std::slice::from_ref(&cam));
    let mut child = Command::new(bin("camera"))
        .args([
            "--station",
            station.file.to_str().unwrap(),
            "--service",
            &cam.service(),
        ])
        .spawn()
        .unwrap();
    let config = station.config();
    let deadline = Instant::now() + Duration::from_secs(10);
    // Wait until its node exists and frames flow.
    let ipc = station.node("test_reader");
    let sub = ipc
        .slice_subscriber(&station_msgs::camera_frame(cam.name, 3))
        .unwrap();
    loop {
        if sub.receive().unwrap().is_some() {
            break;
        }
        assert!(Instant::now() < deadline, "camera never published");
        std::thread::sleep(Duration::from_millis(10));
    }
    kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM).unwrap();
    let status = child.wait().unwrap();
    assert!(status.success(), "camera exited with {status}");
    let nodes = station_ipc::resources::list_nodes(&config).unwrap();
    assert!(
        nodes.iter().all(|n| n.name != cam.service()),
        "camera node left behind: {nodes:?}"
    );
}

#[test]
fn a_camera_without_its_section_names_the_file_and_service() {
    let station = TestStation::new(&[TestCamera::new("solo", 160, 120, 30.0)]);
    let out = Command::new(bin("camera"))
        .args([
            "--station",
            station.file.to_str().unwrap(),
            "--service",
            "nope",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("station.toml") && err.contains("\"nope\""),
        "{err}"
    );
}
