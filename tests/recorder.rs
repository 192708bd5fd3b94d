//! The recorder under the real orchestrator, read back with Foxglove's Python `mcap` reader:
//!
//! - `kill -9` of the recorder mid-episode: the file reads up to at most 1 s before the kill, the
//!   restarted recorder marks it interrupted and leaves it alone, and the next episode records
//!   normally;
//! - a recorder stopped for 0.3 s (a starved machine) loses nothing: its camera queues hold half a
//!   second at 15 Hz, its state queues a second;
//! - a stopped episode is complete (summary, indexes, the metadata records), holds every message
//!   its metadata counts, and takes a label after its stop.

use episode_store::{FileStatus, Label, Store};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_tests::*;
use std::process::Command;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

const START: Duration = Duration::from_secs(60);

/// Sim (wall clock, the arm scene), the arm controller, a synthetic camera and the recorder.
fn recording_station() -> TestStation {
    let cameras = [
        TestCamera::new("wrist", 64, 48, 15.0),
        TestCamera::new("overhead", 64, 48, 15.0),
    ];
    // A recorder stopped by the test for 2.5 s must not be taken for hung.
    let station = TestStation::with_station_fields(
        &cameras,
        "scene = \"arm\"\nheartbeat_timeout_ms = 5000\n",
    );
    let mut text = std::fs::read_to_string(&station.file).unwrap();
    text += "\n[[service]]\nname = \"sim\"\nbinary = \"sim\"\n\
             critical = true\nrestart = { policy = \"never\", max_restarts = 0 }\n\
             [service.sim]\nseed = 11\n\
             \n[[service]]\nname = \"arm\"\nbinary = \"arm\"\ndepends_on = [\"sim\"]\n\
             [service.arm]\nbackend = \"sim\"\n\
             \n[[service]]\nname = \"recorder\"\nbinary = \"recorder\"\n\
             restart = { policy = \"always\", backoff_initial_ms = 20, backoff_max_ms = 500, max_restarts = 5 }\n\
             [service.recorder]\ndir = \"episodes\"\nflush_ms = 200\nmin_free_mb = 0\n\
             operator = \"station-test\"\njpeg_cameras = [\"overhead\"]\n";
    std::fs::write(&station.file, text).unwrap();
    station
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// What the Python reader found in `file`.
fn read_mcap(file: &std::path::Path) -> serde_json::Value {
    let script = repo_root().join("tests/support/read_mcap.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(file)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "{} {}: {} (the Python mcap reader is installed by tools/setup.sh)",
        script.display(),
        file.display(),
        output_text(&out)
    );
    serde_json::from_slice(&out.stdout).expect("the reader prints JSON")
}

/// The recording station, up, with a node of the test's own.
fn up() -> (
    TestStation,
    Orchestrator,
    station_ipc::Ipc,
    station_msgs::OrchestratorStatus,
) {
    for b in [
        "sim",
        "arm",
        "camera",
        "recorder",
        "station-cmd",
        "orchestrator",
    ] {
        let _ = bin(b);
    }
    let station = recording_station();
    let orchestrator = station.up();
    let ipc = station.node("recorder_test");
    let status = wait_status(&ipc, START, all_ready).expect("the station comes up");
    (station, orchestrator, ipc, status)
}

#[test]
fn a_killed_recorder_loses_at_most_a_second_and_the_next_episode_is_whole() {
    let (station, _orchestrator, ipc, status) = up();
    let first_pid = service_pid(&status, "recorder").unwrap();

    let out = station_cmd(&station, &["episode", "start", "--task", "reach"]);
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("recording episode 1"),
        "{}",
        output_text(&out)
    );
    std::thread::sleep(Duration::from_secs(3));
    kill(Pid::from_raw(first_pid as i32), Signal::SIGKILL).unwrap();
    let killed_ns = unix_ns();

    // The orchestrator restarts it; the new one marks the cut episode interrupted.
    wait_status(&ipc, START, |s| {
        all_ready(s) && service_pid(s, "recorder").is_some_and(|p| p != first_pid)
    })
    .expect("the recorder is restarted");
    let store = Store::open(&station.dir.join("episodes")).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while store.load(1).unwrap().status == FileStatus::Recording && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let cut = store.load(1).unwrap();
    assert_eq!(cut.status, FileStatus::Interrupted);
    assert_eq!(
        (cut.task.as_str(), cut.operator.as_str()),
        ("reach", "station-test")
    );
    assert_eq!(
        (cut.scene.as_deref(), cut.sim_seed),
        (Some("arm"), Some(11))
    );
    let cut_bytes = std::fs::metadata(store.mcap_path(1)).unwrap().len();
    let read = read_mcap(&store.mcap_path(1));
    assert_eq!(read["complete"], false, "{read}");
    let last = read["last_log_time"]
        .as_u64()
        .expect("messages before the kill");
    assert!(
        last + 1_000_000_000 >= killed_ns,
        "the file ends {} ms before the kill: {read}",
        (killed_ns - last) / 1_000_000
    );
    assert!(
        read["topics"]["arm/state/v1"].as_u64().unwrap() > 500,
        "{read}"
    );
    assert_eq!(read["bad_json"], 0, "{read}");

    // The next episode records normally, stops complete, and takes a label after its stop.
    let out = station_cmd(&station, &["episode", "start", "--task", "reach"]);
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("recording episode 2"),
        "{}",
        output_text(&out)
    );
    std::thread::sleep(Duration::from_secs(1));
    // A recorder that falls behind (stopped for 2.5 s: 37 frames a camera, 8 queued for it)
    // loses samples, and says so: in the episode's metadata and in `orchestrator status`, exactly
    // as many as are missing from the file.
    let second_pid =
        service_pid(&wait_status(&ipc, START, all_ready).unwrap(), "recorder").unwrap();
    kill(Pid::from_raw(second_pid as i32), Signal::SIGSTOP).unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    kill(Pid::from_raw(second_pid as i32), Signal::SIGCONT).unwrap();
    let lost_status = wait_status(&ipc, Duration::from_secs(10), |s| {
        s.services()
            .iter()
            .any(|r| r.name.as_str() == "recorder" && r.samples_lost > 0)
    });
    std::thread::sleep(Duration::from_secs(1));
    station_cmd(&station, &["episode", "stop"]);
    station_cmd(&station, &["episode", "success", "--note", "reached"]);
    let meta = store.load(2).unwrap();
    eprintln!(
        "episode 2: {:?}, lost {:?}",
        meta.messages, meta.samples_lost
    );
    assert_eq!(meta.status, FileStatus::Complete);
    assert_eq!(
        (meta.label, meta.label_note.as_str()),
        (Label::Success, "reached")
    );
    let read = read_mcap(&store.mcap_path(2));
    assert_eq!(read["complete"], true, "{read}");
    assert_eq!(read["stopped_by"], serde_json::Value::Null, "{read}");
    // Every message the metadata counts is in the file.
    for (topic, n) in &meta.messages {
        assert_eq!(read["topics"][topic].as_u64(), Some(*n), "{topic}: {read}");
    }
    let total: u64 = meta.messages.values().sum();
    assert_eq!(read["summary_messages"].as_u64(), Some(total), "{read}");
    assert!(meta.messages["arm/state/v1"] > 1000, "{meta:?}");
    // The sim's judgement of its task is recorded (10 Hz) and kept in the metadata: the arm
    // scene has no task to judge.
    assert!(meta.messages["sim/task/outcome/v1"] > 10, "{meta:?}");
    let judged = meta.sim_outcome.as_ref().expect("the sim's outcome");
    assert_eq!(
        (judged.verdict.as_str(), &judged.failure),
        ("no_task", &None)
    );
    let lost = meta
        .samples_lost
        .get("camera/wrist/frame/v1")
        .copied()
        .unwrap_or(0);
    assert!(lost > 0, "2.5 s without reading: {meta:?}");
    // Each loss counted is a gap in the file's sequence (the sim's topics count steps instead).
    for topic in [
        "arm/state/v1",
        "camera/wrist/frame/v1",
        "camera/overhead/frame/v1",
    ] {
        let counted = meta.samples_lost.get(topic).copied().unwrap_or(0);
        let gaps = read["seq_gaps"].get(topic).and_then(|g| g.as_u64());
        assert_eq!(gaps.unwrap_or(0), counted, "{topic}: {read}");
    }
    let reported = lost_status.expect("orchestrator status shows the recorder's losses");
    let recorder = reported
        .services()
        .iter()
        .find(|r| r.name.as_str() == "recorder")
        .unwrap();
    assert!(recorder.samples_lost > 0 && recorder.samples_lost <= meta.total_lost());
    let table = Command::new(bin("orchestrator"))
        .args(["status"])
        .arg(&station.file)
        .output()
        .unwrap();
    assert!(
        String::from_utf8_lossy(&table.stdout).contains("LOST"),
        "{}",
        output_text(&table)
    );
    assert!(meta.messages["camera/wrist/frame/v1"] > 10, "{meta:?}");
    assert_eq!(
        read["schemas"]["camera/wrist/frame/v1"], "foxglove.RawImage",
        "{read}"
    );
    assert_eq!(
        read["schemas"]["tf/ee"], "foxglove.FrameTransform",
        "{read}"
    );
    for record in ["clock", "episode", "episode_end"] {
        assert!(read["metadata"][record].is_object(), "{record}: {read}");
    }
    assert_eq!(read["metadata"]["episode"]["task"], "reach", "{read}");
    // A recorder stopped for 0.3 s (300 arm states, 4-5 frames a camera: more than the newest-frame
    // readers' queue of 2, within the recorder's 8) catches up from its deep queues and loses nothing.
    let out = station_cmd(&station, &["episode", "start", "--task", "reach"]);
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("recording episode 3"),
        "{}",
        output_text(&out)
    );
    std::thread::sleep(Duration::from_secs(1));
    kill(Pid::from_raw(second_pid as i32), Signal::SIGSTOP).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    kill(Pid::from_raw(second_pid as i32), Signal::SIGCONT).unwrap();
    std::thread::sleep(Duration::from_secs(1));
    station_cmd(&station, &["episode", "stop"]);
    let meta = store.load(3).unwrap();
    eprintln!(
        "episode 3: {:?}, lost {:?}",
        meta.messages, meta.samples_lost
    );
    assert_eq!(meta.status, FileStatus::Complete);
    assert_eq!(meta.total_lost(), 0, "{:?}", meta.samples_lost);
    for camera in ["camera/wrist/frame/v1", "camera/overhead/frame/v1"] {
        assert!(meta.messages[camera] >= 25, "2.4 s at 15 Hz: {meta:?}");
    }
    let read = read_mcap(&store.mcap_path(3));
    for (topic, n) in &meta.messages {
        assert_eq!(read["topics"][topic].as_u64(), Some(*n), "{topic}: {read}");
    }
    // No gap in the sequences of the file (the sim's topics count steps, not messages).
    for topic in [
        "arm/state/v1",
        "camera/wrist/frame/v1",
        "camera/overhead/frame/v1",
    ] {
        assert!(read["seq_gaps"].get(topic).is_none(), "{topic}: {read}");
    }

    // The restart left the cut file as it was.
    assert_eq!(
        std::fs::metadata(store.mcap_path(1)).unwrap().len(),
        cut_bytes
    );
    assert_eq!(store.load(1).unwrap().status, FileStatus::Interrupted);
}

#[test]
fn episode_events_without_an_episode_are_refused_by_name() {
    let (station, _orchestrator, _ipc, _) = up();
    let out = Command::new(bin("station-cmd"))
        .arg("--station")
        .arg(&station.file)
        .args(["episode", "stop"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no episode is recording"),
        "{}",
        output_text(&out)
    );
    // The event's fields take 64 / 32 / 128 bytes, as the station file's recorder table does: one
    // more is refused by name, not cut; exactly as many is taken whole.
    let long = |n: usize| "x".repeat(n);
    for (args, field) in [
        (
            vec!["episode", "start", "--task", &long(65)],
            "--task: 65 bytes, at most 64",
        ),
        (
            vec!["episode", "start", "--operator", &long(33)],
            "--operator: 33 bytes, at most 32",
        ),
        (
            vec!["episode", "failure", "--note", &long(129)],
            "--note: 129 bytes, at most 128",
        ),
    ] {
        let out = Command::new(bin("station-cmd"))
            .arg("--station")
            .arg(&station.file)
            .args(&args)
            .output()
            .unwrap();
        assert!(
            !out.status.success() && output_text(&out).contains(field),
            "{}",
            output_text(&out)
        );
    }
    let task = long(64);
    station_cmd(
        &station,
        &["episode", "start", "--task", &task, "--operator", &long(32)],
    );
    station_cmd(&station, &["episode", "stop"]);
    let meta = Store::open(&station.dir.join("episodes"))
        .unwrap()
        .load(1)
        .unwrap();
    assert_eq!((meta.task.len(), meta.operator.len()), (64, 32));
}
