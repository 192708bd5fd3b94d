//! The whole run on the tiny config without a PyTorch side: every case timed, the report written,
//! and the missing PyTorch side named in the report instead of failing the run.

use std::path::{Path, PathBuf};

use clap::Parser;
use policy_bench::CASES;
use policy_bench::bench::{self, Options};

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("policy-bench-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn options(extra: &[&str], out: &Path) -> Options {
    let mut args = vec![
        "policy-bench",
        "--models",
        "tiny",
        "--reps",
        "2",
        "--warmup",
        "0",
        "--out",
    ];
    let out = out.to_str().expect("temp path is UTF-8");
    args.push(out);
    args.extend_from_slice(extra);
    Options::parse_from(args)
}

#[test]
fn candle_side_alone_times_every_case_and_writes_the_report() {
    let out = out_dir("no-torch");
    let report = bench::run(&options(&["--no-torch"], &out)).expect("run");
    assert_eq!(report.configs.len(), 1);
    let c = &report.configs[0];
    assert_eq!(c.name, "tiny");
    for (key, _) in CASES {
        let s = c
            .candle
            .summary
            .get(key)
            .unwrap_or_else(|| panic!("no {key}"));
        assert_eq!(s.n, 2, "{key}");
        assert!(
            s.p50_ms > 0.0 && s.p50_ms <= s.p90_ms && s.p90_ms <= s.max_ms,
            "{key}: {s:?}"
        );
    }
    assert!(c.torch.is_none() && c.check.is_none());
    assert_eq!(c.torch_unavailable.as_deref(), Some("--no-torch"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("policy.json")).unwrap()).unwrap();
    assert_eq!(
        json["configs"][0]["candle"]["samples_ns"]["chunk"]
            .as_array()
            .unwrap()
            .len(),
        2
    );
    let md = std::fs::read_to_string(out.join("policy.md")).unwrap();
    assert!(md.contains("No PyTorch side: --no-torch."), "{md}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_missing_interpreter_is_reported_not_fatal() {
    let out = out_dir("no-python");
    let report = bench::run(&options(&["--python", "/nonexistent/python3"], &out)).expect("run");
    let why = report.configs[0]
        .torch_unavailable
        .as_deref()
        .expect("reason");
    assert!(why.contains("cannot start /nonexistent/python3"), "{why}");
    assert!(report.configs[0].candle.summary.contains_key("chunk"));
    let _ = std::fs::remove_dir_all(&out);
}
