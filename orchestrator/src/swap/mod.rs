//! `orchestrator swap <service> <checkpoint>` (docs/architecture.md section 5): the client, the parts of the
//! swap that `up` runs which need no process (the shadow comparison of chunk pairs and the checks
//! of a request), and in [`machine`] the state machine `up` runs.
//!
//! The client publishes one [`SwapRequest`] on `orchestrator/swap/request` and prints the
//! [`SwapProgress`] lines `up` answers under its request id until the last one says whether the
//! new instance is live.

pub(crate) mod machine;

use crate::{load_station, status::fetch_status, with_cli_node};
use anyhow::{Context, bail};
use station_msgs::{
    ACTION_DIM, ActionChunk, CHUNK_ACTIONS, FixedStr, MAX_PATH, SwapOutcome, SwapRequest,
    monotonic_ns,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The parts of an action row: translation (m), rotation (6D, unitless), hand joints (rad).
pub const PARTS: [(&str, std::ops::Range<usize>); 3] = [
    ("translation", 0..3),
    ("rotation", 3..9),
    ("hand", 9..ACTION_DIM),
];

/// Largest and RMS difference of one part over every compared action.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PartDivergence {
    pub max_abs: f64,
    pub rms: f64,
}

/// How far a shadow instance's chunks are from the live ones, over the pairs seen so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Divergence {
    pub pairs: u32,
    max_abs: [f64; 3],
    sum_sq: [f64; 3],
    count: [u64; 3],
}

impl Divergence {
    /// Adds one pair (the same request answered by both instances).
    pub fn add(
        &mut self,
        live: &[[f32; ACTION_DIM]; CHUNK_ACTIONS],
        new: &[[f32; ACTION_DIM]; CHUNK_ACTIONS],
    ) {
        self.pairs += 1;
        for (a, b) in live.iter().zip(new) {
            for (p, (_, range)) in PARTS.iter().enumerate() {
                for k in range.clone() {
                    let d = (a[k] as f64 - b[k] as f64).abs();
                    // A NaN difference must show, not vanish in max() (which drops NaNs).
                    if d.is_nan() || self.max_abs[p].is_nan() {
                        self.max_abs[p] = f64::NAN;
                    } else {
                        self.max_abs[p] = self.max_abs[p].max(d);
                    }
                    self.sum_sq[p] += d * d;
                    self.count[p] += 1;
                }
            }
        }
    }

    pub fn part(&self, p: usize) -> PartDivergence {
        PartDivergence {
            max_abs: self.max_abs[p],
            rms: if self.count[p] > 0 {
                (self.sum_sq[p] / self.count[p] as f64).sqrt()
            } else {
                0.0
            },
        }
    }

    /// One line per part, e.g. `translation: max 0.0021 rms 0.0008`.
    pub fn lines(&self) -> Vec<String> {
        PARTS
            .iter()
            .enumerate()
            .map(|(p, (name, range))| {
                let d = self.part(p);
                format!(
                    "shadow divergence over {} pairs, {name} ({} values an action): max {:.6} rms {:.6}",
                    self.pairs,
                    range.len(),
                    d.max_abs,
                    d.rms
                )
            })
            .collect()
    }
}

/// Chunks of two instances waiting for their partner (same `request_seq`).
#[derive(Default)]
pub struct ShadowPairs {
    live: Vec<(u64, Box<[[f32; ACTION_DIM]; CHUNK_ACTIONS]>)>,
    new: Vec<(u64, Box<[[f32; ACTION_DIM]; CHUNK_ACTIONS]>)>,
    pub divergence: Divergence,
}

/// Requests older than this many unpaired chunks are given up (one instance skipped them).
const UNPAIRED_KEPT: usize = 16;

impl ShadowPairs {
    /// Takes a chunk of either instance; returns true when it completed a pair.
    pub fn see(&mut self, chunk: &ActionChunk, live_instance: u64, new_instance: u64) -> bool {
        let (mine, other) = if chunk.policy_instance == live_instance {
            (&mut self.live, &mut self.new)
        } else if chunk.policy_instance == new_instance {
            (&mut self.new, &mut self.live)
        } else {
            return false;
        };
        if let Some(k) = other.iter().position(|(seq, _)| *seq == chunk.request_seq) {
            let (_, partner) = other.swap_remove(k);
            if chunk.policy_instance == live_instance {
                self.divergence.add(&chunk.actions, &partner);
            } else {
                self.divergence.add(&partner, &chunk.actions);
            }
            return true;
        }
        if mine.len() >= UNPAIRED_KEPT {
            mine.remove(0);
        }
        mine.push((chunk.request_seq, Box::new(chunk.actions)));
        false
    }
}

/// Why a checkpoint folder cannot be swapped to, checked before any process starts.
pub fn check_checkpoint(path: &Path) -> Result<(), String> {
    if !path.is_absolute() {
        return Err(format!(
            "checkpoint {} is not an absolute path",
            path.display()
        ));
    }
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => Err(format!("checkpoint {} is not a directory", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            Err(format!("checkpoint {} does not exist", path.display()))
        }
        Err(e) => Err(format!("checkpoint {}: {e}", path.display())),
    }
}

/// The client's options.
#[derive(Debug, Clone)]
pub struct SwapArgs {
    pub station: PathBuf,
    /// The overlay the station runs with.
    pub overlay: Option<PathBuf>,
    pub service: String,
    pub checkpoint: PathBuf,
    pub shadow_pairs: u32,
    pub timeout: Option<Duration>,
}

/// Asks the running `up` to swap and prints its progress; Ok once the new instance is live.
pub fn swap(args: &SwapArgs) -> anyhow::Result<()> {
    let station = load_station(&args.station, args.overlay.as_deref())?;
    // Relative to where the command is typed, like any path argument.
    let checkpoint = std::path::absolute(&args.checkpoint)
        .with_context(|| format!("checkpoint {}", args.checkpoint.display()))?;
    let text = checkpoint
        .to_str()
        .with_context(|| format!("checkpoint {} is not UTF-8", checkpoint.display()))?;
    if text.len() >= MAX_PATH {
        bail!(
            "checkpoint path {text} is longer than {} bytes",
            MAX_PATH - 1
        );
    }
    let timeout = args.timeout.unwrap_or(station.ready_timeout);
    with_cli_node(&station, "swap", |ipc| {
        // Fails fast, with the usual message, when no orchestrator runs the station.
        fetch_status(ipc, &station, Duration::from_secs(2))?;
        let progress = ipc.subscriber(&station_msgs::swap_progress())?;
        let requests = ipc.publisher(&station_msgs::swap_request())?;
        let request_id = ((std::process::id() as u64) << 32) | (monotonic_ns() & 0xFFFF_FFFF);
        let request = SwapRequest {
            seq: 1,
            stamp_ns: monotonic_ns(),
            request_id,
            shadow_pairs: args.shadow_pairs,
            timeout_ms: timeout.as_millis() as u64,
            service: FixedStr::new(&args.service),
            checkpoint: FixedStr::new(text),
            ..Default::default()
        };
        requests
            .send(&request)
            .map_err(|e| anyhow::anyhow!("swap request not sent: {e}"))?;
        // Ready, shadow and switch each get the timeout; stopping the old one the stop timeout.
        let patience = timeout * 3 + station.stop_timeout * 2 + Duration::from_secs(5);
        let deadline = Instant::now() + patience;
        let mut answered = false;
        while Instant::now() < deadline {
            while let Some(line) = progress.receive()? {
                if line.request_id != request_id {
                    continue;
                }
                answered = true;
                match SwapOutcome::from_code(line.outcome) {
                    Some(SwapOutcome::Progress) => println!("{}", line.text),
                    Some(SwapOutcome::Succeeded) => {
                        println!("{}", line.text);
                        return Ok(());
                    }
                    _ => bail!("{}", line.text),
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        if answered {
            bail!("no end of the swap within {} s", patience.as_secs())
        } else {
            bail!(
                "the orchestrator of {} did not answer the swap request within {} s",
                station.path.display(),
                patience.as_secs()
            )
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(instance: u64, request_seq: u64, value: f32) -> ActionChunk {
        ActionChunk {
            policy_instance: instance,
            request_seq,
            actions: [[value; ACTION_DIM]; CHUNK_ACTIONS],
            ..Default::default()
        }
    }

    #[test]
    fn pairs_meet_by_request_seq_in_either_order() {
        let mut pairs = ShadowPairs::default();
        assert!(!pairs.see(&chunk(1, 10, 0.0), 1, 2));
        assert!(!pairs.see(&chunk(2, 11, 0.5), 1, 2));
        // Another instance (a stopped one) is no partner.
        assert!(!pairs.see(&chunk(3, 10, 9.0), 1, 2));
        assert!(pairs.see(&chunk(2, 10, 0.25), 1, 2));
        assert!(pairs.see(&chunk(1, 11, 0.0), 1, 2));
        assert_eq!(pairs.divergence.pairs, 2);
        let t = pairs.divergence.part(0);
        assert_eq!(t.max_abs, 0.5);
        // Half the values differ by 0.25, half by 0.5.
        assert!((t.rms - ((0.25f64.powi(2) + 0.5f64.powi(2)) / 2.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn parts_are_measured_apart() {
        let live = [[0.0f32; ACTION_DIM]; CHUNK_ACTIONS];
        let mut new = live;
        new[7][4] = 0.3; // one rotation entry
        new[0][20] = -2.0; // one hand joint
        let mut d = Divergence::default();
        d.add(&live, &new);
        assert_eq!(d.part(0), PartDivergence::default());
        assert!((d.part(1).max_abs - 0.3).abs() < 1e-6);
        let rms = (0.3f64.powi(2) / (6 * CHUNK_ACTIONS) as f64).sqrt();
        assert!((d.part(1).rms - rms).abs() < 1e-6);
        assert_eq!(d.part(2).max_abs, 2.0);
        let lines = d.lines();
        assert!(
            lines[2].starts_with("shadow divergence over 1 pairs, hand (16 values"),
            "{}",
            lines[2]
        );
        // A NaN is reported, not hidden.
        new[1][0] = f32::NAN;
        d.add(&live, &new);
        assert!(d.part(0).max_abs.is_nan());
    }

    #[test]
    fn checkpoints_are_checked_before_anything_starts() {
        let dir = std::env::temp_dir().join(format!("swap-check-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(check_checkpoint(&dir), Ok(()));
        let missing = dir.join("nope");
        let e = check_checkpoint(&missing).unwrap_err();
        assert!(
            e.contains(&missing.display().to_string()) && e.contains("does not exist"),
            "{e}"
        );
        std::fs::write(dir.join("file"), "").unwrap();
        assert!(
            check_checkpoint(&dir.join("file"))
                .unwrap_err()
                .contains("is not a directory")
        );
        assert!(
            check_checkpoint(Path::new("rel"))
                .unwrap_err()
                .contains("not an absolute path")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
