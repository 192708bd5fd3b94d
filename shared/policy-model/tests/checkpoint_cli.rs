//! `policy-checkpoint init` then `check` on the result.

use std::process::Command;

#[test]
fn init_then_check() {
    let dir = std::env::temp_dir().join(format!("policy-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let bin = env!("CARGO_BIN_EXE_policy-checkpoint");
    let out = Command::new(bin)
        .args(["init", "--config", "tiny", "--seed", "4", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A second init into the same folder refuses to overwrite.
    let again = Command::new(bin)
        .args(["init", "--config", "tiny", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!again.status.success());
    let out = Command::new(bin)
        .args(["check", "--rounds", "1"])
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let params = policy_model::checkpoint::parameter_count(&policy_model::PolicyConfig::tiny());
    assert!(stdout.contains("tiny-untrained@"), "{stdout}");
    assert!(
        stdout.contains(&format!("parameters  {params}")),
        "{stdout}"
    );
    assert!(stdout.contains("warm-up 0"), "{stdout}");
    // A broken folder fails with the tensor in the message.
    let weights = dir.join("model.safetensors");
    let mut ts = candle_core::safetensors::load(&weights, &candle_core::Device::Cpu).unwrap();
    ts.remove("unet.final_conv.1.weight");
    candle_core::safetensors::save(&ts, &weights).unwrap();
    let out = Command::new(bin).arg("check").arg(&dir).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unet.final_conv.1.weight"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `import-lerobot` on the lerobot fixture, `check` on the result, `export-lerobot` back.
#[test]
fn import_check_export_lerobot() {
    let dir = std::env::temp_dir().join(format!("policy-cli-lerobot-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let bin = env!("CARGO_BIN_EXE_policy-checkpoint");
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tools/reference/fixtures/lerobot_checkpoint/checkpoint");
    let ours = dir.join("ours");
    let run = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(bin).args(args).output().unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned()
                + &String::from_utf8_lossy(&out.stderr),
        )
    };
    let import: [&std::ffi::OsStr; 4] = [
        "import-lerobot".as_ref(),
        fixture.as_os_str(),
        "--out".as_ref(),
        ours.as_os_str(),
    ];
    let (ok, text) = run(&import);
    assert!(ok, "{text}");
    assert!(text.contains("plays rows 1.."), "{text}");
    // A second import into the same folder refuses to overwrite.
    let (ok, _) = run(&import);
    assert!(!ok);
    let (ok, text) = run(&[
        "check".as_ref(),
        "--rounds".as_ref(),
        "1".as_ref(),
        ours.as_os_str(),
    ]);
    assert!(ok, "{text}");
    assert!(
        text.contains("played      rows 1.. of the chunk (15 rows)"),
        "{text}"
    );
    let back = dir.join("lerobot");
    let (ok, text) = run(&[
        "export-lerobot".as_ref(),
        ours.as_os_str(),
        "--out".as_ref(),
        back.as_os_str(),
    ]);
    assert!(ok, "{text}");
    assert!(back.join("policy_preprocessor.json").is_file());
    std::fs::remove_dir_all(&dir).unwrap();
}
