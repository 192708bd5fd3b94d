//! Writing one episode's MCAP file: channels made on first use, every message stamped twice (when the
//! recorder took it, `log_time`; when it was true, `publish_time`), both in Unix time through
//! the file's one anchor between CLOCK_MONOTONIC and the wall clock.
//!
//! The open chunk is written out at least every `flush` interval (and whenever it passes its
//! size), so a recorder killed mid-episode leaves a file readable up to at most that interval
//! before the kill. The finished file has its summary and indexes.

use crate::EpisodeFileError;
use episode_store::{EpisodeMeta, FileStatus, Store};
use foxglove::Encode;
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use serde::Serialize;
use station_config::RecorderCompression;
use station_msgs::{CameraFrameHeader, PixelFormat, Pose};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Uncompressed bytes after which a chunk is closed (one 640x480 RGB frame is 0.9 MiB).
const CHUNK_BYTES: u64 = 4 * 1024 * 1024;

/// CLOCK_MONOTONIC and CLOCK_REALTIME read together.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockAnchor {
    pub monotonic_ns: u64,
    pub unix_ns: u64,
}

impl ClockAnchor {
    pub fn now() -> Self {
        let monotonic_ns = station_msgs::monotonic_ns();
        let unix_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        Self {
            monotonic_ns,
            unix_ns,
        }
    }

    /// A monotonic stamp in Unix time.
    pub fn to_unix(&self, monotonic_ns: u64) -> u64 {
        (self.unix_ns as i128 + monotonic_ns as i128 - self.monotonic_ns as i128).max(0) as u64
    }
}

/// The episode being written.
pub struct EpisodeFile {
    writer: Writer<BufWriter<File>>,
    path: PathBuf,
    meta: EpisodeMeta,
    anchor: ClockAnchor,
    channels: HashMap<String, u16>,
    schemas: HashMap<String, u16>,
    flush_every: Duration,
    last_flush: Instant,
    /// Bytes of message data written (before compression).
    bytes: u64,
    messages: u64,
    lost: u64,
    /// The encode buffer, reused.
    buf: Vec<u8>,
}

fn mcap_err(path: &Path) -> impl FnOnce(mcap::McapError) -> EpisodeFileError + '_ {
    move |e| EpisodeFileError::Write {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

impl EpisodeFile {
    /// Creates the episode's file; `meta` (status `recording`) is saved first, so a file on disk
    /// always has its metadata.
    pub fn create(
        store: &Store,
        meta: EpisodeMeta,
        compression: RecorderCompression,
        flush_every: Duration,
        anchor: ClockAnchor,
    ) -> Result<Self, EpisodeFileError> {
        store.save(&meta)?;
        let path = store.mcap_path(meta.index);
        let file = File::create_new(&path).map_err(|e| EpisodeFileError::Write {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let options = WriteOptions::new()
            .compression(match compression {
                RecorderCompression::Zstd => Some(Compression::Zstd),
                RecorderCompression::Lz4 => Some(Compression::Lz4),
                RecorderCompression::None => None,
            })
            .chunk_size(Some(CHUNK_BYTES))
            // Compression on one worker thread of its own, off the loop that drains the topics.
            .compression_threads(1)
            .library(concat!("station recorder ", env!("CARGO_PKG_VERSION")));
        let writer = options
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mcap_err(&path))?;
        let mut episode = Self {
            writer,
            path,
            meta,
            anchor,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            flush_every,
            last_flush: Instant::now(),
            bytes: 0,
            messages: 0,
            lost: 0,
            buf: Vec::with_capacity(4096),
        };
        episode.write_start_metadata()?;
        Ok(episode)
    }

    fn write_start_metadata(&mut self) -> Result<(), EpisodeFileError> {
        let clock = Metadata {
            name: "clock".into(),
            metadata: BTreeMap::from([
                (
                    "monotonic_ns".to_string(),
                    self.anchor.monotonic_ns.to_string(),
                ),
                ("unix_ns".to_string(), self.anchor.unix_ns.to_string()),
                (
                    "note".to_string(),
                    "message times are CLOCK_MONOTONIC stamps moved to Unix time by this one \
                     anchor: unix = unix_ns + (monotonic - monotonic_ns)"
                        .to_string(),
                ),
            ]),
        };
        self.writer
            .write_metadata(&clock)
            .map_err(mcap_err(&self.path))?;
        let episode = Metadata {
            name: "episode".into(),
            metadata: flat_strings(&self.meta),
        };
        self.writer
            .write_metadata(&episode)
            .map_err(mcap_err(&self.path))
    }

    pub fn meta(&self) -> &EpisodeMeta {
        &self.meta
    }

    pub fn meta_mut(&mut self) -> &mut EpisodeMeta {
        &mut self.meta
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn messages(&self) -> u64 {
        self.messages
    }

    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Counts `n` messages of `topic` that never reached the file.
    pub fn count_lost(&mut self, topic: &str, n: u64) {
        if n == 0 {
            return;
        }
        self.lost += n;
        match self.meta.samples_lost.get_mut(topic) {
            Some(c) => *c += n,
            None => {
                self.meta.samples_lost.insert(topic.to_string(), n);
            }
        }
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: Option<foxglove::Schema>,
        encoding: &str,
    ) -> Result<u16, EpisodeFileError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = match schema {
            None => 0,
            Some(s) => match self.schemas.get(s.name.as_str()) {
                Some(&id) => id,
                None => {
                    let id = self
                        .writer
                        .add_schema(&s.name, &s.encoding, &s.data)
                        .map_err(mcap_err(&self.path))?;
                    self.schemas.insert(s.name, id);
                    id
                }
            },
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, encoding, &BTreeMap::new())
            .map_err(mcap_err(&self.path))?;
        self.channels.insert(topic.to_string(), id);
        self.meta.messages.entry(topic.to_string()).or_insert(0);
        Ok(id)
    }

    fn write_buf(
        &mut self,
        channel_id: u16,
        topic: &str,
        seq: u64,
        received_ns: u64,
        stamp_ns: u64,
    ) -> Result<(), EpisodeFileError> {
        let header = MessageHeader {
            channel_id,
            sequence: seq as u32,
            log_time: self.anchor.to_unix(received_ns),
            publish_time: self.anchor.to_unix(stamp_ns),
        };
        self.writer
            .write_to_known_channel(&header, &self.buf)
            .map_err(mcap_err(&self.path))?;
        self.bytes += self.buf.len() as u64;
        self.messages += 1;
        if let Some(c) = self.meta.messages.get_mut(topic) {
            *c += 1;
        }
        Ok(())
    }

    /// A station message as JSON (schemaless: Foxglove reads and plots its fields).
    pub fn write_json<T: Serialize>(
        &mut self,
        topic: &str,
        seq: u64,
        received_ns: u64,
        stamp_ns: u64,
        msg: &T,
    ) -> Result<(), EpisodeFileError> {
        let channel = self.channel(topic, None, "json")?;
        self.buf.clear();
        // A message of numbers, fixed strings and arrays always serialises.
        serde_json::to_writer(&mut self.buf, msg).expect("station messages serialise");
        self.write_buf(channel, topic, seq, received_ns, stamp_ns)
    }

    /// A message of one of Foxglove's well-known schemas, protobuf-encoded.
    pub fn write_foxglove<M: Encode>(
        &mut self,
        topic: &str,
        seq: u64,
        received_ns: u64,
        stamp_ns: u64,
        msg: &M,
    ) -> Result<(), EpisodeFileError> {
        let channel = self.channel(topic, M::get_schema(), &M::get_message_encoding())?;
        self.buf.clear();
        msg.encode(&mut self.buf)
            .map_err(|e| EpisodeFileError::Encode {
                topic: topic.to_string(),
                message: e.to_string(),
            })?;
        self.write_buf(channel, topic, seq, received_ns, stamp_ns)
    }

    /// A camera frame as `foxglove.RawImage`, stamped at the middle of its exposure.
    pub fn write_frame(
        &mut self,
        topic: &str,
        header: &CameraFrameHeader,
        pixels: &[u8],
        received_ns: u64,
        frame_id: &str,
    ) -> Result<(), EpisodeFileError> {
        let encoding = match header.pixel_format() {
            Some(PixelFormat::Rgb8) => "rgb8",
            Some(PixelFormat::Bgr8) => "bgr8",
            Some(PixelFormat::Gray8) => "mono8",
            None => {
                return Err(EpisodeFileError::Encode {
                    topic: topic.to_string(),
                    message: format!("unknown pixel format code {}", header.pixel_format),
                });
            }
        };
        let image = foxglove::messages::RawImage {
            timestamp: Some(timestamp(self.anchor.to_unix(header.exposure_ns))),
            frame_id: frame_id.to_string(),
            width: header.width,
            height: header.height,
            encoding: encoding.to_string(),
            step: header.stride,
            data: bytes::Bytes::copy_from_slice(pixels),
        };
        self.write_foxglove(topic, header.seq, received_ns, header.exposure_ns, &image)
    }

    /// A camera frame encoded as JPEG, as `foxglove.CompressedImage`, stamped at the middle of
    /// its exposure.
    pub fn write_jpeg(
        &mut self,
        topic: &str,
        header: &CameraFrameHeader,
        jpeg: &[u8],
        received_ns: u64,
        frame_id: &str,
    ) -> Result<(), EpisodeFileError> {
        let image = foxglove::messages::CompressedImage {
            timestamp: Some(timestamp(self.anchor.to_unix(header.exposure_ns))),
            frame_id: frame_id.to_string(),
            data: bytes::Bytes::copy_from_slice(jpeg),
            format: "jpeg".to_string(),
        };
        self.write_foxglove(topic, header.seq, received_ns, header.exposure_ns, &image)
    }

    /// A pose as `foxglove.FrameTransform` from `parent` to `child`.
    pub fn write_pose(
        &mut self,
        topic: &str,
        seq: u64,
        received_ns: u64,
        stamp_ns: u64,
        pose: &Pose,
        parent: &str,
        child: &str,
    ) -> Result<(), EpisodeFileError> {
        let [x, y, z] = pose.position_m;
        let [qx, qy, qz, qw] = pose.orientation_xyzw;
        let transform = foxglove::messages::FrameTransform {
            timestamp: Some(timestamp(self.anchor.to_unix(stamp_ns))),
            parent_frame_id: parent.to_string(),
            child_frame_id: child.to_string(),
            translation: Some(foxglove::messages::Vector3 { x, y, z }),
            rotation: Some(foxglove::messages::Quaternion {
                x: qx,
                y: qy,
                z: qz,
                w: qw,
            }),
        };
        self.write_foxglove(topic, seq, received_ns, stamp_ns, &transform)
    }

    /// Writes the open chunk out when `flush_every` has passed since the last time.
    pub fn flush_due(&mut self) -> Result<bool, EpisodeFileError> {
        if self.last_flush.elapsed() < self.flush_every {
            return Ok(false);
        }
        self.writer.flush().map_err(mcap_err(&self.path))?;
        self.last_flush = Instant::now();
        Ok(true)
    }

    /// Ends the file (summary, indexes, synced to disk) and saves its metadata as `complete`.
    pub fn finish(
        mut self,
        store: &Store,
        end_reason: Option<&str>,
    ) -> Result<EpisodeMeta, EpisodeFileError> {
        let end = Metadata {
            name: "episode_end".into(),
            metadata: BTreeMap::from([
                ("messages".to_string(), self.messages.to_string()),
                ("samples_lost".to_string(), self.lost.to_string()),
                (
                    "end_reason".to_string(),
                    end_reason.unwrap_or("stopped").to_string(),
                ),
            ]),
        };
        self.writer
            .write_metadata(&end)
            .map_err(mcap_err(&self.path))?;
        self.writer.finish().map_err(mcap_err(&self.path))?;
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| EpisodeFileError::Write {
                path: self.path.clone(),
                message: e.error().to_string(),
            })?;
        file.sync_all().map_err(|e| EpisodeFileError::Write {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        self.meta.status = FileStatus::Complete;
        self.meta.ended_unix_ns = Some(ClockAnchor::now().unix_ns);
        self.meta.end_reason = end_reason.map(str::to_string);
        self.meta.bytes = file.metadata().map_or(0, |m| m.len());
        store.save(&self.meta)?;
        Ok(self.meta)
    }
}

fn timestamp(unix_ns: u64) -> foxglove::messages::Timestamp {
    // u32 seconds run to 2106.
    foxglove::messages::Timestamp::new(
        (unix_ns / 1_000_000_000) as u32,
        (unix_ns % 1_000_000_000) as u32,
    )
}

/// The metadata's fields as MCAP metadata strings (nested values as JSON).
fn flat_strings(meta: &EpisodeMeta) -> BTreeMap<String, String> {
    let value = serde_json::to_value(meta).expect("episode metadata serialises");
    let mut out = BTreeMap::new();
    if let serde_json::Value::Object(map) = value {
        for (k, v) in map {
            let text = match v {
                serde_json::Value::String(s) => s,
                serde_json::Value::Null => continue,
                other => other.to_string(),
            };
            out.insert(k, text);
        }
    }
    out
}
