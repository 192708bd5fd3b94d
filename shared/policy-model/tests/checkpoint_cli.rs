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
