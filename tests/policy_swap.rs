//! `orchestrator swap` with the real `policy` process and checkpoints made by
//! `policy-checkpoint`: the new instance loads and warms up beside the live one, is checked against
//! the chunk budget and swapped in; a corrupt checkpoint is refused with the policy's own reason
//! and the old instance stays live. The executor is the stand-in in hold mode (it plays nothing,
//! so it takes a new instance on receipt): the robot side of a swap is the station test's.

use nix::sys::signal::kill;
use nix::unistd::Pid;
use station_msgs::{Heartbeat, ServiceState, SwapPhase};
use station_tests::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const START: Duration = Duration::from_secs(60);

fn init_checkpoint(dir: &Path, seed: u64) -> PathBuf {
    init_tiny_checkpoint(&bin("policy-checkpoint"), dir, seed).unwrap_or_else(|e| panic!("{e}"));
    dir.to_path_buf()
}

/// Three synthetic cameras (the tiny config's), the real policy on checkpoint `live` (seed 1)
/// and the stand-in executor in hold mode.
fn station() -> (TestStation, PathBuf) {
    let cameras: Vec<TestCamera> = ["wrist_top", "wrist_bottom", "overhead"]
        .into_iter()
        .map(|c| TestCamera::new(c, 96, 96, 15.0))
        .collect();
    let station = TestStation::with_station_fields(&cameras, "ready_timeout_ms = 60000\n");
    let live = init_checkpoint(&station.dir.join("live"), 1);
    add_policy_and_holding_executor(&station, "live");
    (station, live)
}

fn swap(station: &TestStation, checkpoint: &Path) -> Output {
    Command::new(bin("orchestrator"))
        .args(["swap", "policy"])
        .arg(checkpoint)
        .args(["--timeout-s", "60"])
        .arg("--station")
        .arg(&station.file)
        .output()
        .expect("orchestrator swap runs")
}

#[test]
fn the_real_policy_swaps_to_a_new_checkpoint_and_refuses_a_corrupt_one() {
    let (station, live) = station();
    let orch = station.up();
    let ipc = station.node("test_reader");
    let status = wait_status(&ipc, START, all_ready).unwrap_or_else(|| panic!("{}", orch.log()));
    let old_pid = service_pid(&status, "policy").unwrap();
    assert_eq!(
        status.policy.checkpoint.as_str(),
        live.display().to_string()
    );

    // A corrupt checkpoint: the good one's weights cut in half.
    let corrupt = init_checkpoint(&station.dir.join("corrupt"), 7);
    let weights = corrupt.join("model.safetensors");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let out = swap(&station, &corrupt);
    assert!(!out.status.success(), "{}", output_text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("swap failed, policy instance 1 stays live: policy#2 exited with code"),
        "{}",
        output_text(&out)
    );
    // The policy's own reason reaches the client.
    assert!(
        err.contains("model.safetensors") || err.contains(&corrupt.display().to_string()),
        "{}",
        output_text(&out)
    );
    assert!(
        err.contains("policy instance 1 stays live"),
        "{}",
        output_text(&out)
    );
    let after = wait_status(&ipc, Duration::from_secs(2), |_| true).unwrap();
    assert_eq!(service_pid(&after, "policy"), Some(old_pid));
    assert_eq!(
        (after.policy.live_instance, after.policy.swap_phase),
        (1, SwapPhase::Idle as u32)
    );
    let beat = ipc.subscriber(&station_msgs::heartbeat("policy")).unwrap();
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut seen: Option<Heartbeat> = None;
    while seen.is_none() && Instant::now() < deadline {
        seen = beat.latest().unwrap().map(|b| *b);
        std::thread::sleep(Duration::from_millis(20));
    }
    let seen = seen.expect("the old policy keeps its heartbeat");
    assert_eq!(
        (seen.pid, seen.state),
        (old_pid, ServiceState::Active as u32)
    );

    // A good one (seed 7) is swapped in.
    let good = init_checkpoint(&station.dir.join("good"), 7);
    let out = swap(&station, &good);
    assert!(
        out.status.success(),
        "{}\n{}",
        output_text(&out),
        orch.log()
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("policy#3 ready after"), "{said}");
    assert!(said.contains("warm-up inference p50"), "{said}");
    // Instance 2 failed; the good one is instance 3.
    assert!(said.contains("instance 3"), "{said}");
    let after = wait_status(&ipc, Duration::from_secs(2), |_| true).unwrap();
    let new_pid = service_pid(&after, "policy").unwrap();
    assert_ne!(new_pid, old_pid);
    assert_eq!(after.policy.live_instance, 3);
    assert_eq!(after.policy.checkpoint.as_str(), good.display().to_string());
    assert!(
        kill(Pid::from_raw(old_pid as i32), None).is_err(),
        "old policy still runs"
    );
    let beat = ipc
        .subscriber(&station_msgs::heartbeat("policy#3"))
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        if let Some(b) = beat.latest().unwrap() {
            assert_eq!(b.pid, new_pid);
            assert_eq!(b.service.as_str(), "policy#3");
            break;
        }
        assert!(Instant::now() < deadline, "no heartbeat from policy#3");
        std::thread::sleep(Duration::from_millis(20));
    }
}
