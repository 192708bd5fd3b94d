//! One process of a service: how it is started (arguments, its own process group, a
//! parent-death signal), its output forwarded into the orchestrator's log, and how its end is
//! told.

use anyhow::Context;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_config::ServiceSpec;
use station_service::process_name;
use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub(crate) fn process_alive(pid: i32) -> bool {
    // Signal 0 checks existence; a zombie child still counts until reaped, which is what we want.
    kill(Pid::from_raw(pid), None).is_ok()
}

/// The last lines a process wrote to stderr, and whether its stderr has closed.
#[derive(Clone, Default)]
pub(crate) struct StderrTail(Arc<Mutex<(VecDeque<String>, bool)>>);

const STDERR_TAIL_LINES: usize = 4;
pub(crate) const STDERR_GRACE: Duration = Duration::from_millis(500);

impl StderrTail {
    pub(crate) fn push(&self, line: &str) {
        let Ok(mut tail) = self.0.lock() else { return };
        if tail.0.len() == STDERR_TAIL_LINES {
            tail.0.pop_front();
        }
        tail.0.push_back(line.to_string());
    }

    pub(crate) fn close(&self) {
        if let Ok(mut tail) = self.0.lock() {
            tail.1 = true;
        }
    }

    /// True once the process's stderr reached its end: every line is in.
    pub(crate) fn closed(&self) -> bool {
        self.0.lock().map_or(true, |t| t.1)
    }

    /// The last non-empty line, which is where our binaries put their final error.
    pub(crate) fn last(&self) -> Option<String> {
        let tail = self.0.lock().ok()?;
        tail.0.iter().rev().find(|l| !l.trim().is_empty()).cloned()
    }

    pub(crate) fn clear(&self) {
        if let Ok(mut tail) = self.0.lock() {
            *tail = Default::default();
        }
    }
}

/// Waits on processes told to stop; SIGKILL past their deadline.
pub(crate) fn reap(stopping: &mut Vec<(String, Child, Instant)>, now: Instant) {
    stopping.retain_mut(|(name, child, deadline)| match child.try_wait() {
        Ok(Some(status)) => {
            println!("orchestrator: stopped {name} ({})", describe_exit(status).0);
            false
        }
        Ok(None) if now < *deadline => true,
        _ => {
            eprintln!("orchestrator: {name} ignored SIGTERM, killing it");
            let _ = child.kill();
            let _ = child.wait();
            false
        }
    });
}

/// Starts one process of a service: `--station <file> [--overlay <file>] --service <name>`, for
/// a policy service `--checkpoint <dir> --instance <N>`, then an external service's `args` after
/// `--`.
pub(crate) fn spawn_process(
    station_path: &Path,
    overlay: Option<&Path>,
    spec: &ServiceSpec,
    instance: u64,
    checkpoint: Option<&Path>,
    stderr_tail: &StderrTail,
) -> anyhow::Result<Child> {
    let mut cmd = Command::new(&spec.binary);
    cmd.arg("--station").arg(station_path);
    if let Some(overlay) = overlay {
        cmd.arg("--overlay").arg(overlay);
    }
    cmd.arg("--service").arg(&spec.name);
    if let Some(checkpoint) = checkpoint {
        cmd.arg("--checkpoint")
            .arg(checkpoint)
            .arg("--instance")
            .arg(instance.to_string());
    }
    if !spec.args.is_empty() {
        cmd.arg("--").args(&spec.args);
    }
    cmd.envs(&spec.env)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Its own process group: Ctrl-C reaches the orchestrator only, which then stops the
        // services in order instead of all at once.
        .process_group(0);
    let parent = std::process::id();
    // SAFETY: runs between fork and exec; prctl and getppid are async-signal-safe syscalls and
    // nothing here allocates.
    unsafe {
        cmd.pre_exec(move || {
            // If the orchestrator dies (even by SIGKILL) its services get SIGTERM and stop
            // cleanly instead of running unsupervised.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            if libc::getppid() as u32 != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .with_context(|| format!("cannot start {}", spec.binary.display()))?;
    forward_output(&process_name(&spec.name, instance), &mut child, stderr_tail);
    Ok(child)
}

pub(crate) fn describe_exit(status: ExitStatus) -> (String, bool) {
    match (status.code(), status.signal()) {
        (Some(0), _) => ("exited cleanly".into(), true),
        (Some(code), _) => (format!("exited with code {code}"), false),
        (None, Some(sig)) => {
            let name = Signal::try_from(sig).map_or_else(|_| sig.to_string(), |s| s.to_string());
            (format!("was killed by {name}"), false)
        }
        _ => ("ended".into(), false),
    }
}

/// Prefixes each line a service prints with its process name, so the orchestrator's terminal reads as
/// one log of the station. The last stderr lines are kept in `tail`.
pub(crate) fn forward_output(name: &str, child: &mut Child, tail: &StderrTail) {
    pub(crate) fn pump(
        name: String,
        reader: impl std::io::Read + Send + 'static,
        tail: Option<StderrTail>,
    ) {
        std::thread::spawn(move || {
            for line in BufReader::new(reader).lines().map_while(Result::ok) {
                match &tail {
                    Some(tail) => {
                        eprintln!("[{name}] {line}");
                        tail.push(&line);
                    }
                    None => println!("[{name}] {line}"),
                }
            }
            if let Some(tail) = tail {
                tail.close();
            }
        });
    }
    if let Some(out) = child.stdout.take() {
        pump(name.to_string(), out, None);
    }
    if let Some(err) = child.stderr.take() {
        pump(name.to_string(), err, Some(tail.clone()));
    }
}
