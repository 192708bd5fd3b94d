//! The wall time of a run's stages, kept so that a stopped run still counts the time it spent.
//!
//! Each invocation of a stage has its own file, `OUT/timings/<stage>-<start>-<pid>.json`,
//! rewritten every [`TICK`] while the stage runs and once more when it ends: an invocation that is
//! killed (a session that stops, a machine that goes down) loses at most one tick of its time,
//! and the table adds up every invocation of every stage.

use anyhow::Context;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime};

/// How often a running stage writes its time so far.
pub const TICK: Duration = Duration::from_secs(10);

/// Runs `f` as one invocation of `stage`, its wall time kept under `out/timings`.
pub fn timed<T>(
    out: &Path,
    stage: &str,
    f: impl FnOnce() -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    let dir = out.join("timings");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let start_ms = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis());
    let file = dir.join(format!("{stage}-{start_ms}-{}.json", std::process::id()));
    let t0 = Instant::now();
    write(&file, stage, t0, false)?;
    let (done, ticks) = mpsc::channel::<()>();
    let path = &file;
    std::thread::scope(|s| {
        let writer = s.spawn(move || {
            // A write that fails here is retried at the next tick; the last one reports.
            while let Err(mpsc::RecvTimeoutError::Timeout) = ticks.recv_timeout(TICK) {
                let _ = write(path, stage, t0, false);
            }
        });
        let result = f();
        drop(done);
        // A panic of the writer is a bug of this module: pass it on.
        writer.join().expect("the timing writer");
        write(&file, stage, t0, true)?;
        result
    })
}

fn write(file: &Path, stage: &str, t0: Instant, finished: bool) -> anyhow::Result<()> {
    let line = serde_json::json!({
        "stage": stage,
        "wall_s": t0.elapsed().as_secs_f64(),
        "finished": finished,
    });
    // Write then rename: a kill between the two leaves the previous tick's file whole.
    let tmp = file.with_extension("json.tmp");
    std::fs::write(&tmp, format!("{line}\n"))
        .and_then(|()| std::fs::rename(&tmp, file))
        .with_context(|| format!("cannot write {}", file.display()))
}

/// Seconds spent in each stage under `out`, over all of its invocations (finished or not).
pub fn stage_seconds(out: &Path) -> anyhow::Result<BTreeMap<String, f64>> {
    let mut seconds = BTreeMap::new();
    let dir = out.join("timings");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(seconds);
    };
    for entry in entries {
        let path = entry?.path();
        if path.extension().is_none_or(|e| e != "json") {
            continue;
        }
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a stage's timing", path.display()))?;
        let stage = v["stage"]
            .as_str()
            .with_context(|| format!("{}: no stage", path.display()))?;
        *seconds.entry(stage.to_string()).or_default() += v["wall_s"].as_f64().unwrap_or(0.0);
    }
    Ok(seconds)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_invocation_of_a_stage_counts_and_a_killed_one_keeps_its_last_tick() {
        let out = std::env::temp_dir().join(format!("recipe-timing-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        timed(&out, "train", || {
            std::thread::sleep(Duration::from_millis(30));
            Ok(())
        })
        .unwrap();
        let failed: anyhow::Result<()> = timed(&out, "train", || anyhow::bail!("stopped"));
        assert!(failed.is_err(), "the stage's error is passed on");
        // A killed invocation: its file as the last tick left it.
        std::fs::write(
            out.join("timings/train-1-1.json"),
            r#"{"stage":"train","wall_s":120.0,"finished":false}"#,
        )
        .unwrap();
        timed(&out, "eval", || Ok(())).unwrap();
        let s = stage_seconds(&out).unwrap();
        assert!(s["train"] >= 120.03 && s["train"] < 121.0, "{s:?}");
        assert!(s["eval"] < 1.0, "{s:?}");
        assert_eq!(s.len(), 2);
        std::fs::remove_dir_all(&out).unwrap();
    }
}
