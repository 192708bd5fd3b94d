//! `orchestrator up` checks the station's data-flow graph and role tables before it starts
//! anything; `orchestrator graph` prints and draws the graph.

use station_tests::{TestStation, bin};
use std::process::Command;

/// A station of `services` (station-file text after the `[station]` table), in the bread scene.
fn station(services: &str) -> TestStation {
    let station = TestStation::with_station_fields(&[], "scene = \"bread\"\n");
    let mut text = std::fs::read_to_string(&station.file).unwrap();
    text += services;
    std::fs::write(&station.file, text).unwrap();
    station
}

const SIM: &str = "\n[[service]]\nname = \"sim\"\nbinary = \"sim\"\n";
const ARM: &str = "\n[[service]]\nname = \"arm\"\nbinary = \"arm\"\ndepends_on = [\"sim\"]\n";
const HAND: &str = "\n[[service]]\nname = \"hand\"\nbinary = \"hand\"\ndepends_on = [\"sim\"]\n";

fn executor(name: &str) -> String {
    format!(
        "\n[[service]]\nname = \"{name}\"\nbinary = \"executor\"\n[service.executor]\nstart_mode = \"hold\"\n"
    )
}

/// `orchestrator up` on `station`: it must fail at once with one line naming the file, the line
/// of `at_line` (the first line starting with it, after `after`) and `field`, and start nothing.
fn refused(station: &TestStation, after: &str, at_line: &str, field: &str, words: &str) {
    let text = std::fs::read_to_string(&station.file).unwrap();
    let from = text.find(after).expect("anchor in the station text");
    let line = text[..from].matches('\n').count()
        + 1
        + text[from..]
            .lines()
            .position(|l| l.starts_with(at_line))
            .expect("line in the station text");
    let out = Command::new(bin("orchestrator"))
        .arg("up")
        .arg(&station.file)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("station.toml:{line}:")),
        "line {line}: {err}"
    );
    assert!(err.contains(field), "{field}: {err}");
    assert!(err.contains(words), "{words}: {err}");
    assert_eq!(err.lines().count(), 1, "one error expected: {err}");
    assert!(station.shm_files().is_empty(), "nothing may start");
    assert!(station.root_files().is_empty(), "nothing may start");
}

#[test]
fn up_refuses_a_subscription_nobody_publishes() {
    // The executor reads both robot states; this station has no arm.
    let st = station(&format!("{SIM}{HAND}{}", executor("executor")));
    refused(
        &st,
        "name = \"executor\"",
        "name = \"executor\"",
        "service[2].role",
        "reads arm/state/v1, which no service of this station publishes",
    );
}

#[test]
fn up_refuses_two_writers_of_the_arm_target() {
    let st = station(&format!(
        "{SIM}{ARM}{HAND}{}{}",
        executor("executor"),
        executor("second_executor")
    ));
    refused(
        &st,
        "name = \"second_executor\"",
        "name = \"second_executor\"",
        "service[4].role",
        "publishes arm/target/v1, which service `executor` already writes: a command topic has exactly one writer",
    );
}

#[test]
fn up_refuses_a_wrong_field_in_a_role_table() {
    let st = station(&format!(
        "{SIM}{ARM}[service.arm]\nbackend = \"sim\"\nstate_timout_ms = 5\n"
    ));
    refused(
        &st,
        "[service.arm]",
        "state_timout_ms",
        "service[1].arm.state_timout_ms",
        "unknown field",
    );
    // A value out of its range names its field too: 20 ms is the robot's own reflex.
    let st = station(&format!(
        "{SIM}{ARM}[service.arm]\nbackend = \"sim\"\nstate_timeout_ms = 20\n"
    ));
    refused(
        &st,
        "[service.arm]",
        "state_timeout_ms",
        "service[1].arm.state_timeout_ms",
        "must be between 1 and 19, got 20",
    );
}

#[test]
fn up_refuses_args_for_a_role_that_has_a_table() {
    let st = station(&format!("{SIM}args = [\"--seed\", \"3\"]\n"));
    refused(
        &st,
        "name = \"sim\"",
        "args",
        "service[0].args",
        "takes its settings from its table ([service.sim])",
    );
}

#[test]
fn graph_prints_the_default_station_and_writes_dot_and_svg() {
    let dir = std::env::temp_dir().join(format!("station-graph-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(bin("orchestrator"))
        .arg("graph")
        .arg(station_tests::repo_root().join("configs/station.toml"))
        .arg("--out")
        .arg(dir.join("station"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Each target topic has the executor as its one writer, read by its controller.
    assert!(
        text.contains("publishes  arm/target/v1                -> arm"),
        "{text}"
    );
    assert!(
        text.contains("reads?     arm/target/v1                <- executor"),
        "{text}"
    );
    assert!(
        text.contains("reads      camera/overhead/frame/v1     <- camera_overhead"),
        "{text}"
    );
    let dot = std::fs::read_to_string(dir.join("station.dot")).unwrap();
    assert!(dot.starts_with("digraph station {"), "{dot}");
    assert!(dot.contains("label=\"arm/target/v1\", style=bold"), "{dot}");
    let svg = std::fs::read_to_string(dir.join("station.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("executor"), "{svg}");
    let _ = std::fs::remove_dir_all(&dir);
}
