//! The mode the executor was last asked to play, kept in a small file so that an executor that is
//! killed and restarted (by the orchestrator, under the same parent) comes back in that mode,
//! with nobody relaying it.
//!
//! The file lives under the station's iceoryx2 root, in a directory of the station's prefix
//! (`<ipc_root>/state-<ipc_prefix>/<process>.mode`), and is written (atomically: a temporary file
//! renamed over it) only when the mode changes. It names the parent process (pid and start
//! time): a file left by an earlier run of the station, under another orchestrator, is ignored,
//! so a fresh `orchestrator up` starts in the station file's mode.

use station_msgs::ExecutorMode;
use std::io;
use std::path::{Path, PathBuf};

pub struct ModeMemory {
    path: PathBuf,
    /// `<pid>:<start time>` of the parent process.
    parent: String,
    /// The mode the file holds for this parent (`None`: no file of ours yet).
    saved: Option<ExecutorMode>,
}

impl ModeMemory {
    /// The file of process `process` of the station with this iceoryx2 root and prefix.
    pub fn path_for(ipc_root: &Path, ipc_prefix: &str, process: &str) -> PathBuf {
        ipc_root
            .join(format!("state-{ipc_prefix}"))
            .join(format!("{process}.mode"))
    }

    /// Opens the file at `path` for this process's parent; the mode it holds for that parent,
    /// if any.
    pub fn open(path: PathBuf) -> (Self, Option<ExecutorMode>) {
        Self::open_for(path, parent_identity())
    }

    /// [`Self::open`] with the parent's identity given (for tests).
    pub fn open_for(path: PathBuf, parent: String) -> (Self, Option<ExecutorMode>) {
        let saved = std::fs::read_to_string(&path)
            .ok()
            .and_then(|text| parse(&text, &parent));
        (
            Self {
                path,
                parent,
                saved,
            },
            saved,
        )
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether `mode` differs from what the file holds (a [`Self::save`] would write).
    pub fn changed(&self, mode: ExecutorMode) -> bool {
        self.saved != Some(mode)
    }

    /// Writes `mode` if it changed. On failure the next call tries again.
    pub fn save(&mut self, mode: ExecutorMode) -> io::Result<()> {
        if !self.changed(mode) {
            return Ok(());
        }
        if let Some(dir) = self.path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let tmp = self.path.with_extension("mode.tmp");
        std::fs::write(
            &tmp,
            format!("mode={} parent={}\n", mode.label(), self.parent),
        )?;
        std::fs::rename(&tmp, &self.path)?;
        self.saved = Some(mode);
        Ok(())
    }

    /// On a clean stop: the file (and its directory, once empty) goes.
    pub fn remove(self) {
        let _ = std::fs::remove_file(&self.path);
        if let Some(dir) = self.path.parent() {
            let _ = std::fs::remove_dir(dir);
        }
    }
}

fn parse(text: &str, parent: &str) -> Option<ExecutorMode> {
    let mut mode = None;
    let mut owner = None;
    for word in text.split_whitespace() {
        match word.split_once('=') {
            Some(("mode", m)) => mode = Some(m),
            Some(("parent", p)) => owner = Some(p),
            _ => {}
        }
    }
    if owner != Some(parent) {
        return None;
    }
    [
        ExecutorMode::Hold,
        ExecutorMode::Teleop,
        ExecutorMode::Policy,
    ]
    .into_iter()
    .find(|m| Some(m.label()) == mode)
}

/// `<pid>:<start time in clock ticks>` of the parent process: unique while the machine runs
/// (a pid alone may be reused).
fn parent_identity() -> String {
    let ppid = std::os::unix::process::parent_id();
    let start = std::fs::read_to_string(format!("/proc/{ppid}/stat"))
        .ok()
        .and_then(|stat| {
            // Fields after the command name (which may hold spaces, in parentheses): state is
            // field 3, the start time field 22.
            let rest = &stat[stat.rfind(')')? + 1..];
            rest.split_whitespace().nth(19).map(str::to_string)
        })
        .unwrap_or_default();
    format!("{ppid}:{start}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mode_is_kept_for_the_same_parent_only() {
        let dir = std::env::temp_dir().join(format!("mode-memory-test-{}", std::process::id()));
        let path = ModeMemory::path_for(&dir, "iox2_", "executor");
        let (mut memory, found) = ModeMemory::open_for(path.clone(), "7:100".into());
        assert_eq!(found, None);
        assert!(memory.changed(ExecutorMode::Hold));
        memory.save(ExecutorMode::Teleop).unwrap();
        assert!(!memory.changed(ExecutorMode::Teleop));
        let (_, found) = ModeMemory::open_for(path.clone(), "7:100".into());
        assert_eq!(found, Some(ExecutorMode::Teleop));
        // Another run of the station: another parent.
        let (memory, found) = ModeMemory::open_for(path.clone(), "7:200".into());
        assert_eq!(found, None);
        memory.remove();
        assert!(!path.exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_parent_identity_names_a_start_time() {
        let id = parent_identity();
        let (pid, start) = id.split_once(':').unwrap();
        assert_eq!(
            pid.parse::<u32>().unwrap(),
            std::os::unix::process::parent_id()
        );
        assert!(start.parse::<u64>().is_ok(), "{id}");
    }
}
