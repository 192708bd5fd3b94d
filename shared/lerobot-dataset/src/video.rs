//! Camera streams as MP4 through the `ffmpeg` program (what lerobot itself encodes with):
//! RGB frames in on a pipe, yuv420p H.264 or AV1 out, frame k at k / fps; and back.

use crate::{LeRobotError, Result};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoCodec {
    /// libx264, crf 18: near-lossless, decodes everywhere.
    H264,
    /// libsvtav1, crf 30: lerobot's own default, a third of the size.
    Av1,
}

impl VideoCodec {
    /// The name in info.json's `video.codec` (ffprobe's codec name).
    pub fn name(self) -> &'static str {
        match self {
            VideoCodec::H264 => "h264",
            VideoCodec::Av1 => "av1",
        }
    }

    fn args(self) -> &'static [&'static str] {
        match self {
            // g 2 as lerobot: a key frame every other frame keeps random access cheap.
            VideoCodec::H264 => &["-c:v", "libx264", "-preset", "fast", "-crf", "18", "-g", "2"],
            VideoCodec::Av1 => &["-c:v", "libsvtav1", "-preset", "8", "-crf", "30", "-g", "2"],
        }
    }
}

fn video_err(path: &Path, message: impl Into<String>) -> LeRobotError {
    LeRobotError::Video {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn spawn(cmd: &mut Command, path: &Path) -> Result<Child> {
    cmd.spawn().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            video_err(
                path,
                "the `ffmpeg` program is not on PATH (apt-get install ffmpeg)",
            )
        } else {
            video_err(path, format!("cannot start ffmpeg: {e}"))
        }
    })
}

/// Reads a child's stderr on a thread of its own, so a chatty ffmpeg never blocks on a full pipe.
fn drain_stderr(child: &mut Child) -> std::thread::JoinHandle<String> {
    let mut stderr = child.stderr.take();
    std::thread::spawn(move || {
        let mut s = String::new();
        if let Some(e) = stderr.as_mut() {
            let _ = e.read_to_string(&mut s);
        }
        s
    })
}

/// One camera stream being encoded.
pub struct VideoEncoder {
    child: Child,
    stdin: Option<ChildStdin>,
    stderr: Option<std::thread::JoinHandle<String>>,
    path: PathBuf,
    frame_bytes: usize,
    frames: u64,
}

impl VideoEncoder {
    /// Starts encoding `width` x `height` RGB8 frames at `fps` into `path` (its folder made).
    pub fn start(path: &Path, width: u32, height: u32, fps: u32, codec: VideoCodec) -> Result<Self> {
        if width % 2 != 0 || height % 2 != 0 {
            return Err(video_err(
                path,
                format!("{width}x{height}: yuv420p needs an even width and height"),
            ));
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(crate::io_err(dir))?;
        }
        let mut cmd = Command::new("ffmpeg");
        cmd.args(["-hide_banner", "-loglevel", "error", "-nostdin", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-s", &format!("{width}x{height}"), "-framerate", &fps.to_string()])
            .args(["-i", "pipe:0"])
            .args(codec.args())
            .args(["-pix_fmt", "yuv420p", "-an"])
            .arg(path)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = spawn(&mut cmd, path)?;
        let stdin = child.stdin.take();
        let stderr = Some(drain_stderr(&mut child));
        Ok(Self {
            child,
            stdin,
            stderr,
            path: path.to_path_buf(),
            frame_bytes: width as usize * height as usize * 3,
            frames: 0,
        })
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Appends one frame (RGB8, rows packed).
    pub fn push(&mut self, rgb: &[u8]) -> Result<()> {
        if rgb.len() != self.frame_bytes {
            return Err(video_err(
                &self.path,
                format!("frame of {} bytes, the stream takes {}", rgb.len(), self.frame_bytes),
            ));
        }
        let stdin = self.stdin.as_mut().ok_or_else(|| video_err(&self.path, "already finished"))?;
        if let Err(e) = stdin.write_all(rgb) {
            // ffmpeg died: its stderr says why.
            let why = self.finish_inner().err().map_or(e.to_string(), |x| x.to_string());
            return Err(video_err(&self.path, format!("encoder stopped: {why}")));
        }
        self.frames += 1;
        Ok(())
    }

    fn finish_inner(&mut self) -> Result<()> {
        drop(self.stdin.take());
        let status = self
            .child
            .wait()
            .map_err(|e| video_err(&self.path, format!("wait: {e}")))?;
        let stderr = self.stderr.take().map(|h| h.join().unwrap_or_default()).unwrap_or_default();
        if !status.success() {
            return Err(video_err(&self.path, format!("{status}: {}", stderr.trim())));
        }
        Ok(())
    }

    /// Closes the stream and waits for the file.
    pub fn finish(mut self) -> Result<u64> {
        self.finish_inner()?;
        Ok(self.frames)
    }
}

impl Drop for VideoEncoder {
    fn drop(&mut self) {
        if self.stdin.is_some() {
            drop(self.stdin.take());
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Every frame of a video as RGB8 (`width` x `height`, rows packed), in presentation order, with
/// no frame dropped or repeated.
pub fn decode_rgb(path: &Path, width: u32, height: u32) -> Result<Vec<Vec<u8>>> {
    if !path.is_file() {
        return Err(video_err(path, "no such video file"));
    }
    let mut cmd = Command::new("ffmpeg");
    cmd.args(["-hide_banner", "-loglevel", "error", "-nostdin", "-i"])
        .arg(path)
        .args(["-fps_mode", "passthrough", "-f", "rawvideo", "-pix_fmt", "rgb24"])
        .args(["-s", &format!("{width}x{height}"), "pipe:1"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = spawn(&mut cmd, path)?;
    let stderr = drain_stderr(&mut child);
    let mut out = child.stdout.take().ok_or_else(|| video_err(path, "no stdout"))?;
    let frame_bytes = width as usize * height as usize * 3;
    let mut frames = Vec::new();
    loop {
        let mut f = vec![0u8; frame_bytes];
        match out.read_exact(&mut f) {
            Ok(()) => frames.push(f),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(video_err(path, format!("read: {e}"))),
        }
    }
    let status = child.wait().map_err(|e| video_err(path, format!("wait: {e}")))?;
    if !status.success() {
        let msg = stderr.join().unwrap_or_default();
        return Err(video_err(path, format!("{status}: {}", msg.trim())));
    }
    Ok(frames)
}

/// The presentation time (s) of every frame, as the container says.
pub fn frame_times(path: &Path) -> Result<Vec<f64>> {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries", "frame=pts_time"])
        .args(["-of", "csv=p=0"])
        .arg(path)
        .output()
        .map_err(|e| video_err(path, format!("cannot run ffprobe: {e}")))?;
    if !out.status.success() {
        return Err(video_err(
            path,
            format!("ffprobe {}: {}", out.status, String::from_utf8_lossy(&out.stderr).trim()),
        ));
    }
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            l.trim()
                .trim_end_matches(',')
                .parse::<f64>()
                .map_err(|e| video_err(path, format!("ffprobe pts_time {l:?}: {e}")))
        })
        .collect()
}
