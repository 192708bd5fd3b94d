//! The real `orchestrator up` on test stations: frames, restarts, crashes, shutdown, clean-up.

use camera::FrameFormat;
use camera::synthetic::read_counter;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_ipc::WaitOutcome;
use station_msgs::{PixelFormat, SupervisedState, monotonic_ns};
use station_tests::*;
use std::time::{Duration, Instant};

const START: Duration = Duration::from_secs(20);

#[test]
fn frames_arrive_at_the_configured_rate_with_increasing_sequence_and_correct_headers() {
    let mut gray = TestCamera::new("side", 160, 120, 20.0);
    gray.pixel_format = "gray8";
    let cams = [TestCamera::new("front", 320, 240, 30.0), gray];
    let station = TestStation::new(&cams);
    let orch = station.up();
    let ipc = station.node("test_reader");
    assert!(
        wait_status(&ipc, START, all_ready).is_some(),
        "station did not become ready:\n{}",
        orch.log()
    );

    for cam in &cams {
        let spec = station
            .load()
            .service(&cam.service())
            .unwrap()
            .camera
            .clone()
            .unwrap();
        let sub = ipc
            .waiting_slice_subscriber(&station_msgs::camera_frame(cam.name, spec.max_readers))
            .unwrap();
        let pf = if cam.pixel_format == "gray8" {
            PixelFormat::Gray8
        } else {
            PixelFormat::Rgb8
        };
        let format = FrameFormat::packed(cam.width, cam.height, pf);
        let period_ns = spec.period().as_nanos() as u64;
        // Drop the history sample and whatever queued before the window starts.
        while sub.receive().unwrap().is_some() {}
        let window = Duration::from_secs(2);
        let start = Instant::now();
        let mut frames = Vec::new();
        while start.elapsed() < window {
            if sub.wait(Duration::from_millis(200)) == WaitOutcome::Interrupted {
                break;
            }
            while let Some(frame) = sub.receive().unwrap() {
                let h = *frame.user_header();
                assert_eq!(
                    (h.width, h.height, h.stride),
                    (cam.width, cam.height, format.stride),
                    "{}",
                    cam.name
                );
                assert_eq!(h.pixel_format(), Some(pf));
                assert_eq!(frame.payload().len(), h.frame_bytes());
                assert!(h.publish_ns >= h.exposure_ns && h.exposure_ns >= h.source_start_ns);
                // The counter drawn into the pixels is the header's sequence number: the frame
                // arrived whole and in place.
                assert_eq!(read_counter(&format, frame.payload()), Some(h.seq));
                frames.push(h);
            }
        }
        let expected = cam.rate_hz * window.as_secs_f64();
        let got = frames.len() as f64;
        assert!(
            (got - expected).abs() <= expected * 0.2,
            "{}: {got} frames in 2 s, expected about {expected}",
            cam.name
        );
        for pair in frames.windows(2) {
            assert_eq!(
                pair[1].seq,
                pair[0].seq + 1,
                "{}: sequence skipped",
                cam.name
            );
            let dt = pair[1].exposure_ns - pair[0].exposure_ns;
            // Exposures sit on the camera's absolute period grid (whole periods apart).
            assert!(
                dt >= period_ns && dt % period_ns == 0,
                "{}: exposure step {dt} ns, period {period_ns}",
                cam.name
            );
        }
    }
}

#[test]
fn a_killed_camera_is_restarted_within_500ms_and_an_open_subscriber_keeps_receiving() {
    let cam = TestCamera::new("wrist", 320, 240, 30.0);
    let station = TestStation::new(std::slice::from_ref(&cam));
    let orch = station.up();
    let ipc = station.node("test_reader");
    let status =
        wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("not ready:\n{}", orch.log()));
    let sub = ipc
        .waiting_slice_subscriber(&station_msgs::camera_frame(cam.name, 3))
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let first_source = loop {
        sub.wait(Duration::from_millis(100));
        if let Some(frame) = sub.latest().unwrap() {
            break frame.user_header().source_start_ns;
        }
        assert!(Instant::now() < deadline, "no frame before the kill");
    };

    let pid = service_pid(&status, &cam.service()).unwrap();
    let killed_ns = monotonic_ns();
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();

    // The same subscriber, untouched, receives frames from the new process.
    let deadline = Instant::now() + Duration::from_secs(5);
    let (new_source, frames_after) = loop {
        sub.wait(Duration::from_millis(100));
        let mut newest = None;
        let mut count = 0;
        while let Some(frame) = sub.receive().unwrap() {
            if frame.user_header().source_start_ns != first_source {
                count += 1;
                newest = Some(frame.user_header().source_start_ns);
            }
        }
        if let Some(src) = newest.filter(|_| count >= 1) {
            // Wait for a few more to be sure it keeps coming.
            let mut more = 0;
            let until = Instant::now() + Duration::from_millis(500);
            while Instant::now() < until {
                sub.wait(Duration::from_millis(100));
                while sub.receive().unwrap().is_some() {
                    more += 1;
                }
            }
            break (src, count + more);
        }
        assert!(
            Instant::now() < deadline,
            "no frame from a restarted camera:\n{}",
            orch.log()
        );
    };
    let restart_ms = (new_source - killed_ns) as f64 / 1e6;
    assert!(restart_ms < 500.0, "camera back after {restart_ms:.0} ms");
    assert!(
        frames_after >= 5,
        "only {frames_after} frames after the restart"
    );
    let status = wait_status(&ipc, Duration::from_secs(5), all_ready).unwrap();
    let svc = status
        .services()
        .iter()
        .find(|s| s.name.as_str() == cam.service())
        .unwrap();
    assert_eq!(svc.restarts, 1);
    assert_ne!(svc.pid, pid);
    assert!(
        svc.last_error.as_str().contains("SIGKILL"),
        "{}",
        svc.last_error
    );
}

#[test]
fn after_the_orchestrator_is_killed_the_next_up_cleans_and_starts() {
    let cam = TestCamera::new("over", 160, 120, 30.0);
    let station = TestStation::new(std::slice::from_ref(&cam));
    let mut first = station.up();
    let status = {
        let ipc = station.node("test_reader");
        wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", first.log()))
    };
    // The worst case: the orchestrator and its service both die by SIGKILL, so nobody cleans.
    // (Stopped first so it cannot restart or clean the camera in between.)
    let camera_pid = service_pid(&status, &cam.service()).unwrap();
    kill(Pid::from_raw(first.pid()), Signal::SIGSTOP).unwrap();
    kill(Pid::from_raw(camera_pid as i32), Signal::SIGKILL).unwrap();
    kill(Pid::from_raw(first.pid()), Signal::SIGKILL).unwrap();
    first
        .wait_exit(Duration::from_secs(5))
        .expect("orchestrator gone");
    // SIGKILL is delivered asynchronously: wait until both nodes read as dead.
    let both_dead = |nodes: &[station_ipc::resources::NodeInfo]| {
        ["orchestrator", cam.service().as_str()]
            .iter()
            .all(|name| nodes.iter().any(|n| n.name == *name && !n.alive))
    };
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut nodes = station_ipc::resources::list_nodes(&station.config()).unwrap();
    while !both_dead(&nodes) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
        nodes = station_ipc::resources::list_nodes(&station.config()).unwrap();
    }
    assert!(both_dead(&nodes), "{nodes:?}");
    assert!(!station.shm_files().is_empty());

    let mut second = station.up();
    // No node of the test's own before the orchestrator is up: iceoryx2 cleans dead nodes when a
    // node is created, and this test is about the orchestrator doing it.
    assert!(
        second.wait_for_log("all 1 services ready", START),
        "{}",
        second.log()
    );
    let ipc = station.node("test_reader2");
    let status = wait_status(&ipc, START, all_ready)
        .unwrap_or_else(|| panic!("second up did not start:\n{}", second.log()));
    assert_eq!(status.orchestrator_pid as i32, second.pid());
    assert!(
        second
            .log()
            .contains("removed stale resources of dead node(s)"),
        "{}",
        second.log()
    );
    let nodes = station_ipc::resources::list_nodes(&station.config()).unwrap();
    assert!(
        nodes.iter().all(|n| n.alive),
        "dead nodes remain: {nodes:?}"
    );
    drop(ipc);
    assert!(
        second.terminate().is_some_and(|s| s.success()),
        "{}",
        second.log()
    );
    assert!(station.shm_files().is_empty(), "{:?}", station.shm_files());
}

#[test]
fn down_stops_every_service_and_leaves_no_iceoryx2_file() {
    let cams = [
        TestCamera::new("a", 160, 120, 30.0),
        TestCamera::new("b", 160, 120, 30.0),
    ];
    let station = TestStation::new(&cams);
    let mut orch = station.up();
    {
        let ipc = station.node("test_reader");
        assert!(
            wait_status(&ipc, START, all_ready).is_some(),
            "{}",
            orch.log()
        );
        assert!(!station.shm_files().is_empty());
    }
    let out = std::process::Command::new(bin("orchestrator"))
        .arg("down")
        .arg(&station.file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "down failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let status = orch
        .wait_exit(Duration::from_secs(10))
        .expect("orchestrator exits after down");
    assert!(status.success(), "{}", orch.log());
    let log = orch.log();
    // Reverse order: b was started after a, so it stops first.
    let (stop_a, stop_b) = (
        log.find("stopped camera_a").unwrap(),
        log.find("stopped camera_b").unwrap(),
    );
    assert!(stop_b < stop_a, "{log}");
    assert!(
        station.shm_files().is_empty(),
        "left in /dev/shm: {:?}",
        station.shm_files()
    );
    assert!(
        station.root_files().is_empty(),
        "left under the root: {:?}",
        station.root_files()
    );
}

#[test]
fn losing_a_critical_service_stops_the_station() {
    let mut critical = TestCamera::new("crit", 160, 120, 30.0);
    critical.critical = true;
    let cams = [TestCamera::new("other", 160, 120, 30.0), critical.clone()];
    let station = TestStation::new(&cams);
    let mut orch = station.up();
    let status = {
        let ipc = station.node("test_reader");
        wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()))
    };
    let pid = service_pid(&status, &critical.service()).unwrap();
    kill(Pid::from_raw(pid as i32), Signal::SIGKILL).unwrap();
    let exit = orch
        .wait_exit(Duration::from_secs(10))
        .expect("orchestrator stops the station");
    assert!(!exit.success());
    let log = orch.log();
    assert!(log.contains("critical service camera_crit"), "{log}");
    assert!(log.contains("stopped camera_other"), "{log}");
    assert!(station.shm_files().is_empty(), "{:?}", station.shm_files());
}

#[test]
fn a_malformed_station_file_starts_nothing_and_names_file_line_and_field() {
    let station = TestStation::new(&[TestCamera::new("x", 160, 120, 30.0)]);
    let text = std::fs::read_to_string(&station.file)
        .unwrap()
        .replace("rate_hz = 30", "rate_hz = 0");
    std::fs::write(&station.file, &text).unwrap();
    let line = text.lines().position(|l| l.starts_with("rate_hz")).unwrap() + 1;
    let out = std::process::Command::new(bin("orchestrator"))
        .arg("up")
        .arg(&station.file)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("station.toml:{line}:")), "{err}");
    assert!(err.contains("rate_hz"), "{err}");
    assert_eq!(err.lines().count(), 1, "one error expected: {err}");
    assert!(station.shm_files().is_empty());
}

#[test]
fn the_default_station_sized_shared_memory_stays_under_128_mib() {
    // The default station's three 640x480 RGB cameras at 30 Hz, on a private prefix.
    let cams = [
        TestCamera::new("wrist_top", 640, 480, 30.0),
        TestCamera::new("wrist_bottom", 640, 480, 30.0),
        TestCamera::new("overhead", 640, 480, 30.0),
    ];
    let station = TestStation::new(&cams);
    let orch = station.up();
    let ipc = station.node("test_reader");
    // A reader on every camera, as the policy and recorder will be.
    let readers: Vec<_> = cams
        .iter()
        .map(|c| {
            ipc.slice_subscriber(&station_msgs::camera_frame(c.name, 3))
                .unwrap()
        })
        .collect();
    let status = wait_status(&ipc, START, |s| {
        all_ready(s) && s.shm_total_bytes > 0 && s.services().iter().all(|x| x.shm_mapped_bytes > 0)
    })
    .unwrap_or_else(|| panic!("{}", orch.log()));
    let total = status.shm_total_bytes;
    assert!(
        total < 128 << 20,
        "station holds {} MiB of shared memory",
        total >> 20
    );
    // Each camera at least maps its own frames.
    for s in status.services() {
        assert!(
            s.shm_mapped_bytes >= 640 * 480 * 3,
            "{} maps {} bytes",
            s.name,
            s.shm_mapped_bytes
        );
        assert_eq!(s.state, SupervisedState::Ready as u32);
    }
    drop(readers);
}
