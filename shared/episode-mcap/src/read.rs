//! One recorded episode read back from its MCAP file: the streams an export needs (arm and hand
//! states and targets, every camera's frames), each on the Unix clock of the sample's own stamp
//! (the file's `publish_time`: when it was true, not when the recorder got it).

use mcap::read::Options;
use memmap2::Mmap;
use prost::Message as _;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What stops an episode file from being read, naming the file (and the topic).
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file: {message}")]
    NotMcap { path: PathBuf, message: String },
    #[error("{path}: {topic}: {message}")]
    Message {
        path: PathBuf,
        topic: String,
        message: String,
    },
    #[error("{path}: camera {camera}: frames out of time order in the file")]
    OutOfOrder { path: PathBuf, camera: String },
}

/// A recorded frame that is not an image we can decode.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ImageError(String);

pub const ARM_STATE: &str = station_msgs::names::ARM_STATE;
pub const HAND_STATE: &str = station_msgs::names::HAND_STATE;
pub const ARM_TARGET: &str = station_msgs::names::ARM_TARGET;
pub const HAND_TARGET: &str = station_msgs::names::HAND_TARGET;

#[derive(Debug, Deserialize)]
struct PoseJson {
    position_m: [f64; 3],
    orientation_xyzw: [f64; 4],
}

impl PoseJson {
    fn flat(&self) -> [f64; 7] {
        let (p, q) = (self.position_m, self.orientation_xyzw);
        [p[0], p[1], p[2], q[0], q[1], q[2], q[3]]
    }
}

#[derive(Debug, Deserialize)]
struct ArmStateJson {
    q_rad: [f64; 7],
    ee_in_base: PoseJson,
}

#[derive(Debug, Deserialize)]
struct HandStateJson {
    actuated_rad: [f64; 16],
    joints_rad: [f64; 20],
}

#[derive(Debug, Deserialize)]
struct ArmTargetJson {
    ee_target_in_base: PoseJson,
}

#[derive(Debug, Deserialize)]
struct HandTargetJson {
    actuated_rad: [f64; 16],
}

#[derive(Debug, Clone, Copy)]
pub struct ArmSample {
    /// Position (m) and orientation quaternion (x, y, z, w) of the end effector in the base.
    pub ee: [f64; 7],
    pub q: [f64; 7],
}

#[derive(Debug, Clone, Copy)]
pub struct HandSample {
    pub actuated: [f64; 16],
    pub joints: [f64; 20],
}

/// A stream of samples in time order (Unix ns).
#[derive(Debug, Clone)]
pub struct Stream<T> {
    pub times: Vec<u64>,
    pub values: Vec<T>,
}

impl<T> Default for Stream<T> {
    fn default() -> Self {
        Self {
            times: Vec::new(),
            values: Vec::new(),
        }
    }
}

impl<T: Copy> Stream<T> {
    fn push(&mut self, t: u64, v: T) {
        self.times.push(t);
        self.values.push(v);
    }
    fn sort(&mut self) {
        if self.times.windows(2).all(|w| w[0] <= w[1]) {
            return;
        }
        let mut idx: Vec<usize> = (0..self.times.len()).collect();
        idx.sort_by_key(|&i| self.times[i]);
        self.times = idx.iter().map(|&i| self.times[i]).collect();
        self.values = idx.iter().map(|&i| self.values[i]).collect();
    }
    pub fn first(&self) -> Option<u64> {
        self.times.first().copied()
    }
    pub fn last(&self) -> Option<u64> {
        self.times.last().copied()
    }
    /// The sample nearest to `t`.
    pub fn nearest(&self, t: u64) -> Option<(u64, T)> {
        let i = self.times.partition_point(|&x| x < t);
        let best = match (i.checked_sub(1), (i < self.times.len()).then_some(i)) {
            (Some(a), Some(b)) => {
                if t - self.times[a] <= self.times[b] - t {
                    a
                } else {
                    b
                }
            }
            (Some(a), None) => a,
            (None, Some(b)) => b,
            (None, None) => return None,
        };
        Some((self.times[best], self.values[best]))
    }
    /// The newest sample stamped at or before `t`.
    pub fn at_or_before(&self, t: u64) -> Option<(u64, T)> {
        let i = self.times.partition_point(|&x| x <= t);
        let i = i.checked_sub(1)?;
        Some((self.times[i], self.values[i]))
    }
}

/// One camera's frames: their exposure times in file order (the order pass two meets them).
#[derive(Debug, Clone, Default)]
pub struct CameraTrack {
    pub topic: String,
    pub times: Vec<u64>,
    pub width: u32,
    pub height: u32,
}

#[derive(Debug)]
pub struct Recording {
    pub path: PathBuf,
    pub arm: Stream<ArmSample>,
    pub hand: Stream<HandSample>,
    pub arm_target: Stream<[f64; 7]>,
    pub hand_target: Stream<[f64; 16]>,
    /// By camera name (`camera/<name>/frame/v1`).
    pub cameras: BTreeMap<String, CameraTrack>,
    /// The file ended before its summary (an interrupted recording): read up to there.
    pub cut_short: Option<String>,
}

/// The camera name of a frame topic.
pub fn camera_of(topic: &str) -> Option<&str> {
    let rest = topic.strip_prefix("camera/")?;
    let (name, tail) = rest.split_once('/')?;
    tail.starts_with("frame").then_some(name)
}

pub fn map(path: &Path) -> Result<Mmap, ReadError> {
    let io = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    // SAFETY: the file is a finished (or abandoned) episode; nothing writes it while we read.
    unsafe { Mmap::map(&file) }.map_err(io)
}

/// Every message in file order, `f(topic, schema name, publish_time, data)`. A file cut short
/// is read up to its last whole record; what stopped the read is returned.
pub fn for_each_message<E: From<ReadError>>(
    path: &Path,
    bytes: &[u8],
    mut f: impl FnMut(&str, &str, u64, &[u8]) -> Result<(), E>,
) -> Result<Option<String>, E> {
    let stream = mcap::MessageStream::new_with_options(bytes, enumset::enum_set!(Options::IgnoreEndMagic))
        .map_err(|e| ReadError::NotMcap {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => return Ok(Some(e.to_string())),
        };
        let schema = m.channel.schema.as_ref().map_or("", |s| s.name.as_str());
        f(&m.channel.topic, schema, m.publish_time, &m.data)?;
    }
    Ok(None)
}

impl Recording {
    /// Pass one: every state and target, and the time and size of every frame.
    pub fn read(path: &Path) -> Result<Self, ReadError> {
        let bytes = map(path)?;
        let mut r = Recording {
            path: path.to_path_buf(),
            arm: Stream::default(),
            hand: Stream::default(),
            arm_target: Stream::default(),
            hand_target: Stream::default(),
            cameras: BTreeMap::new(),
            cut_short: None,
        };
        let bad = |topic: &str, message: String| ReadError::Message {
            path: path.to_path_buf(),
            topic: topic.to_string(),
            message,
        };
        fn parse<T: serde::de::DeserializeOwned>(data: &[u8]) -> Result<T, String> {
            serde_json::from_slice(data).map_err(|e| format!("not the JSON of a station message: {e}"))
        }
        r.cut_short = for_each_message(path, &bytes, |topic, schema, t, data| {
            match topic {
                ARM_STATE => {
                    let s: ArmStateJson = parse(data).map_err(|m| bad(topic, m))?;
                    r.arm.push(t, ArmSample { ee: s.ee_in_base.flat(), q: s.q_rad });
                }
                HAND_STATE => {
                    let s: HandStateJson = parse(data).map_err(|m| bad(topic, m))?;
                    r.hand.push(t, HandSample { actuated: s.actuated_rad, joints: s.joints_rad });
                }
                ARM_TARGET => {
                    let s: ArmTargetJson = parse(data).map_err(|m| bad(topic, m))?;
                    r.arm_target.push(t, s.ee_target_in_base.flat());
                }
                HAND_TARGET => {
                    let s: HandTargetJson = parse(data).map_err(|m| bad(topic, m))?;
                    r.hand_target.push(t, s.actuated_rad);
                }
                _ => {
                    if let Some(cam) = camera_of(topic) {
                        let track = r.cameras.entry(cam.to_string()).or_insert_with(|| CameraTrack {
                            topic: topic.to_string(),
                            ..Default::default()
                        });
                        if track.width == 0 {
                            let img = decode_image(schema, data).map_err(|e| bad(topic, e.to_string()))?;
                            track.width = img.width;
                            track.height = img.height;
                        }
                        track.times.push(t);
                    }
                }
            }
            Ok(())
        })?;
        r.arm.sort();
        r.hand.sort();
        r.arm_target.sort();
        r.hand_target.sort();
        for (name, c) in &r.cameras {
            if !c.times.windows(2).all(|w| w[0] < w[1]) {
                return Err(ReadError::OutOfOrder {
                    path: path.to_path_buf(),
                    camera: name.clone(),
                });
            }
        }
        Ok(r)
    }
}

/// A frame as packed RGB8.
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// A recorded frame (`foxglove.RawImage` rgb8 / bgr8 / mono8, or a JPEG
/// `foxglove.CompressedImage`) as packed RGB8.
pub fn decode_image(schema: &str, data: &[u8]) -> Result<RgbImage, ImageError> {
    let fail = |m: String| Err(ImageError(m));
    match schema {
        "foxglove.RawImage" => {
            let m = foxglove::messages::RawImage::decode(data)
                .map_err(|e| ImageError(format!("bad foxglove.RawImage: {e}")))?;
            let (w, h, step) = (m.width as usize, m.height as usize, m.step as usize);
            let bpp = match m.encoding.as_str() {
                "rgb8" | "bgr8" => 3,
                "mono8" => 1,
                e => return fail(format!("image encoding {e:?}: rgb8, bgr8 or mono8 expected")),
            };
            if step < w * bpp || m.data.len() < step * h {
                return fail(format!("{w}x{h} {} image with step {step} in {} bytes", m.encoding, m.data.len()));
            }
            let mut rgb = Vec::with_capacity(w * h * 3);
            for row in m.data.chunks(step).take(h) {
                let row = &row[..w * bpp];
                match m.encoding.as_str() {
                    "rgb8" => rgb.extend_from_slice(row),
                    "bgr8" => row.chunks_exact(3).for_each(|p| rgb.extend_from_slice(&[p[2], p[1], p[0]])),
                    _ => row.iter().for_each(|&g| rgb.extend_from_slice(&[g, g, g])),
                }
            }
            Ok(RgbImage { width: w as u32, height: h as u32, rgb })
        }
        "foxglove.CompressedImage" => {
            let m = foxglove::messages::CompressedImage::decode(data)
                .map_err(|e| ImageError(format!("bad foxglove.CompressedImage: {e}")))?;
            if m.format != "jpeg" {
                return fail(format!("compressed image format {:?}: only jpeg is recorded", m.format));
            }
            let options = zune_jpeg::zune_core::options::DecoderOptions::default()
                .jpeg_set_out_colorspace(zune_jpeg::zune_core::colorspace::ColorSpace::RGB);
            let mut d = zune_jpeg::JpegDecoder::new_with_options(
                zune_jpeg::zune_core::bytestream::ZCursor::new(&m.data[..]),
                options,
            );
            let rgb = d.decode().map_err(|e| ImageError(format!("bad JPEG: {e:?}")))?;
            let info = d.info().ok_or_else(|| ImageError("JPEG without a frame header".into()))?;
            let (w, h) = (info.width as usize, info.height as usize);
            Ok(RgbImage { width: w as u32, height: h as u32, rgb })
        }
        s => fail(format!("schema {s:?} is not an image")),
    }
}
