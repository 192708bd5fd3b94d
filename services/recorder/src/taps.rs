//! The recorder's inputs: one tap per topic, reading samples in place from shared memory, checking
//! `seq` for gaps (a queue that overflowed before the recorder read it) and writing each sample
//! into the open episode, if any.

use crate::RecorderError;
use crate::episode::EpisodeFile;
use crate::jpeg::JpegLane;
use serde::Serialize;
use station_ipc::iceoryx2::prelude::ZeroCopySend;
use station_ipc::{Ipc, SliceSubscriber, Subscriber};
use station_msgs::{CameraFrameHeader, Pose, Stamped, Topic};

/// What the recorder learns from the samples as they pass (for the episode's metadata).
#[derive(Debug, Default, Clone)]
pub struct Observed {
    /// The executor's live policy instance, from its status.
    pub live_policy_instance: u64,
    /// The model of the newest chunk of the live instance.
    pub policy_id: Option<String>,
    /// While an episode records: the latency trace of each live chunk.
    pub tracing: bool,
    pub chunks: Vec<ChunkTrace>,
    /// The sim's newest judgement of its task (cleared when an episode starts).
    pub task_outcome: Option<station_msgs::SimTaskOutcome>,
}

/// One live chunk on its way, stamps in CLOCK_MONOTONIC ns.
#[derive(Debug, Clone, Copy)]
pub struct ChunkTrace {
    pub seq: u64,
    pub instance: u64,
    pub exposure_ns: u64,
    pub inference_ns: u64,
    pub published_ns: u64,
    pub received_ns: u64,
    pub first_played_ns: Option<u64>,
}

/// Chunks traced in one episode at most (about 90 a minute): a long episode keeps its first.
const MAX_TRACED_CHUNKS: usize = 20_000;

impl Observed {
    /// The episode's traces, in the form its metadata keeps.
    pub fn take_latency(&mut self) -> Vec<episode_store::ChunkLatency> {
        let ms = |ns: u64| ns as f64 / 1e6;
        self.chunks
            .drain(..)
            .map(|c| episode_store::ChunkLatency {
                chunk_seq: c.seq,
                policy_instance: c.instance,
                exposure_to_publish_ms: ms(c.published_ns.saturating_sub(c.exposure_ns)),
                inference_ms: ms(c.inference_ns),
                publish_to_receive_ms: ms(c.received_ns.saturating_sub(c.published_ns)),
                receive_to_first_played_ms: c
                    .first_played_ns
                    .map(|t| ms(t.saturating_sub(c.received_ns))),
                exposure_to_first_played_ms: c
                    .first_played_ns
                    .map(|t| ms(t.saturating_sub(c.exposure_ns))),
            })
            .collect()
    }
}

/// Counts the messages missing between consecutive `seq`s of each writer. A writer is told apart
/// by a key (a policy instance, a camera's process start); a `seq` that goes back is a restarted
/// writer, not a loss. Writers beyond the few tracked take the oldest slot.
#[derive(Debug, Default, Clone)]
pub struct GapCounter {
    writers: [(u64, u64); 4],
    used: usize,
    next_slot: usize,
}

impl GapCounter {
    /// Messages lost before `seq` of writer `key`, whose `seq` grows by `stride` a message.
    pub fn see(&mut self, key: u64, seq: u64, stride: u64) -> u64 {
        for slot in &mut self.writers[..self.used] {
            if slot.0 == key {
                let last = slot.1;
                slot.1 = seq;
                return if seq > last {
                    ((seq - last) / stride.max(1)).saturating_sub(1)
                } else {
                    0
                };
            }
        }
        let slot = if self.used < self.writers.len() {
            self.used += 1;
            self.used - 1
        } else {
            self.next_slot = (self.next_slot + 1) % self.writers.len();
            self.next_slot
        };
        self.writers[slot] = (key, seq);
        0
    }
}

/// One topic's input.
pub trait Tap {
    fn topic(&self) -> &str;
    /// Takes every sample waiting; writes them into `episode` when one is open. Returns the
    /// samples taken and those found missing (while an episode is open).
    fn drain(
        &mut self,
        episode: &mut Option<EpisodeFile>,
        observed: &mut Observed,
    ) -> Result<(u64, u64), RecorderError>;
}

/// How a message type is recorded beyond its JSON.
pub trait Recorded: Stamped + Serialize + Copy + core::fmt::Debug + ZeroCopySend + 'static {
    /// Which writer sent it, for the gap check.
    fn writer_key(&self) -> u64 {
        0
    }
    /// How much `seq` grows from one message to the next.
    const SEQ_STRIDE: u64 = 1;
    /// A pose to record as a `foxglove.FrameTransform` too: (topic, parent frame, child frame).
    fn pose(&self) -> Option<(&'static str, &'static str, &'static str, &Pose)> {
        None
    }
    fn observe(&self, _observed: &mut Observed, _received_ns: u64) {}
}

impl Recorded for station_msgs::ArmState {
    fn pose(&self) -> Option<(&'static str, &'static str, &'static str, &Pose)> {
        Some(("tf/ee", "base", "ee", &self.ee_in_base))
    }
}

impl Recorded for station_msgs::ArmTarget {
    fn pose(&self) -> Option<(&'static str, &'static str, &'static str, &Pose)> {
        Some(("tf/ee_target", "base", "ee_target", &self.ee_target_in_base))
    }
}

impl Recorded for station_msgs::ActionChunk {
    fn writer_key(&self) -> u64 {
        self.policy_instance
    }
    fn observe(&self, observed: &mut Observed, received_ns: u64) {
        if self.policy_instance != observed.live_policy_instance {
            return;
        }
        if observed.policy_id.as_deref() != Some(self.model_id.as_str()) {
            observed.policy_id = Some(self.model_id.as_str().to_string());
        }
        if observed.tracing && observed.chunks.len() < MAX_TRACED_CHUNKS {
            observed.chunks.push(ChunkTrace {
                seq: self.seq,
                instance: self.policy_instance,
                exposure_ns: self.observation_stamps_ns[station_msgs::OBS_HORIZON - 1],
                inference_ns: self.total_ns,
                published_ns: self.stamp_ns,
                received_ns,
                first_played_ns: None,
            });
        }
    }
}

impl Recorded for station_msgs::ExecutorStatus {
    fn observe(&self, observed: &mut Observed, _received_ns: u64) {
        observed.live_policy_instance = self.live_policy_instance;
        // The first status that shows a traced chunk playing: its first action went out.
        if let Some(c) =
            observed.chunks.iter_mut().rev().find(|c| {
                c.seq == self.playing_chunk_seq && c.instance == self.playing_policy_instance
            })
            && c.first_played_ns.is_none()
        {
            c.first_played_ns = Some(self.stamp_ns);
        }
    }
}

impl Recorded for station_msgs::HandState {}
impl Recorded for station_msgs::HandTarget {}
impl Recorded for station_msgs::TeleopCommand {}
impl Recorded for station_msgs::PolicyRequest {}
impl Recorded for station_msgs::ExecutorControl {}
impl Recorded for station_msgs::SimWorldState {
    const SEQ_STRIDE: u64 = station_msgs::SimWorldState::EVERY_STEPS;
}
impl Recorded for station_msgs::SimTaskOutcome {
    const SEQ_STRIDE: u64 = station_msgs::SimTaskOutcome::EVERY_STEPS;
    fn observe(&self, observed: &mut Observed, _received_ns: u64) {
        observed.task_outcome = Some(*self);
    }
}
impl Recorded for station_msgs::ExecutorRequest {}
impl Recorded for station_msgs::EpisodeEvent {}

/// A fixed-size topic.
pub struct TypedTap<T: Recorded> {
    sub: Subscriber<T>,
    topic: String,
    gaps: Option<GapCounter>,
}

impl<T: Recorded> TypedTap<T> {
    /// `gap_check`: false for topics with any number of clients (requests), whose `seq`s are
    /// each client's own.
    pub fn open(ipc: &Ipc, topic: &Topic<T>, gap_check: bool) -> Result<Self, RecorderError> {
        Ok(Self {
            // The deep queue where the topic has one (the 1 kHz states).
            sub: ipc.deep_subscriber(topic)?,
            topic: topic.name().to_string(),
            gaps: gap_check.then(GapCounter::default),
        })
    }
}

impl<T: Recorded> Tap for TypedTap<T> {
    fn topic(&self) -> &str {
        &self.topic
    }

    fn drain(
        &mut self,
        episode: &mut Option<EpisodeFile>,
        observed: &mut Observed,
    ) -> Result<(u64, u64), RecorderError> {
        let (mut taken, mut lost) = (0, 0);
        while let Some(sample) = self.sub.receive()? {
            let msg: &T = sample.payload();
            let received_ns = station_msgs::monotonic_ns();
            taken += 1;
            let missing = self
                .gaps
                .as_mut()
                .map_or(0, |g| g.see(msg.writer_key(), msg.seq(), T::SEQ_STRIDE));
            msg.observe(observed, received_ns);
            let Some(ep) = episode.as_mut() else { continue };
            lost += missing;
            ep.count_lost(&self.topic, missing);
            ep.write_json(&self.topic, msg.seq(), received_ns, msg.stamp_ns(), msg)?;
            if let Some((topic, parent, child, pose)) = msg.pose() {
                ep.write_pose(
                    topic,
                    msg.seq(),
                    received_ns,
                    msg.stamp_ns(),
                    pose,
                    parent,
                    child,
                )?;
            }
        }
        Ok((taken, lost))
    }
}

/// One camera's frames: the pixels go from shared memory into the file's encoder, or, for a
/// camera recorded as JPEG, to the JPEG worker.
pub struct FrameTap {
    sub: SliceSubscriber<CameraFrameHeader>,
    topic: String,
    camera: String,
    gaps: GapCounter,
    jpeg: Option<JpegLane>,
}

impl FrameTap {
    pub fn open(
        ipc: &Ipc,
        camera: &str,
        max_readers: usize,
        jpeg: Option<JpegLane>,
    ) -> Result<Self, RecorderError> {
        let topic = station_msgs::camera_frame(camera, max_readers);
        Ok(Self {
            // The deep queue: a recorder starved of CPU for a moment loses no frame.
            sub: ipc.deep_slice_subscriber(&topic)?,
            topic: topic.name().to_string(),
            camera: camera.to_string(),
            gaps: GapCounter::default(),
            jpeg,
        })
    }
}

impl Tap for FrameTap {
    fn topic(&self) -> &str {
        &self.topic
    }

    fn drain(
        &mut self,
        episode: &mut Option<EpisodeFile>,
        _observed: &mut Observed,
    ) -> Result<(u64, u64), RecorderError> {
        let (mut taken, mut lost) = (0, 0);
        while let Some(frame) = self.sub.receive()? {
            let received_ns = station_msgs::monotonic_ns();
            let header = *frame.user_header();
            taken += 1;
            let missing = self.gaps.see(header.source_start_ns, header.seq, 1);
            let Some(ep) = episode.as_mut() else { continue };
            lost += missing;
            ep.count_lost(&self.topic, missing);
            let pixels = frame.payload();
            let bytes = header.frame_bytes().min(pixels.len());
            let pixels = &pixels[..bytes];
            match &self.jpeg {
                Some(lane) => {
                    let episode = ep.meta().index;
                    if !lane.submit(
                        &self.topic,
                        &self.camera,
                        &header,
                        pixels,
                        received_ns,
                        episode,
                    ) {
                        // The worker is behind: this frame is lost, and counted.
                        lost += 1;
                        ep.count_lost(&self.topic, 1);
                    }
                }
                None => ep.write_frame(&self.topic, &header, pixels, received_ns, &self.camera)?,
            }
        }
        Ok((taken, lost))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use station_msgs::{ActionChunk, ExecutorStatus};

    #[test]
    fn a_live_chunk_is_traced_from_exposure_to_the_executor_playing_it() {
        let mut o = Observed {
            tracing: true,
            ..Default::default()
        };
        let status = |seq: u64, playing: u64, instance: u64| ExecutorStatus {
            stamp_ns: 1_000_000_000 + seq * 66_000_000,
            live_policy_instance: 2,
            playing_chunk_seq: playing,
            playing_policy_instance: instance,
            ..Default::default()
        };
        status(0, 0, 0).observe(&mut o, 0);
        let chunk = |seq: u64, instance: u64| ActionChunk {
            seq,
            policy_instance: instance,
            observation_stamps_ns: [900_000_000, 950_000_000],
            total_ns: 20_000_000,
            stamp_ns: 980_000_000,
            model_id: station_msgs::FixedStr::new("ckpt-a"),
            ..Default::default()
        };
        chunk(5, 2).observe(&mut o, 981_000_000);
        // A shadow instance's chunk is not the live one's: not traced.
        chunk(9, 3).observe(&mut o, 982_000_000);
        status(1, 4, 2).observe(&mut o, 0); // still the previous chunk
        status(2, 5, 2).observe(&mut o, 0); // chunk 5 plays: 1.132 s
        status(3, 5, 2).observe(&mut o, 0); // the first time counts
        assert_eq!(o.policy_id.as_deref(), Some("ckpt-a"));
        let trace = o.take_latency();
        assert_eq!(trace.len(), 1);
        let t = &trace[0];
        assert_eq!((t.chunk_seq, t.policy_instance), (5, 2));
        assert!((t.exposure_to_publish_ms - 30.0).abs() < 1e-9);
        assert!((t.inference_ms - 20.0).abs() < 1e-9);
        assert!((t.publish_to_receive_ms - 1.0).abs() < 1e-9);
        assert!((t.receive_to_first_played_ms.unwrap() - 151.0).abs() < 1e-9);
        assert!((t.exposure_to_first_played_ms.unwrap() - 182.0).abs() < 1e-9);
        assert!(o.take_latency().is_empty());
    }

    #[test]
    fn gaps_are_counted_per_writer_and_a_restart_is_no_loss() {
        let mut g = GapCounter::default();
        assert_eq!(g.see(0, 1, 1), 0);
        assert_eq!(g.see(0, 2, 1), 0);
        assert_eq!(g.see(0, 5, 1), 2, "3 and 4 are missing");
        assert_eq!(g.see(0, 1, 1), 0, "a restarted writer starts again");
        assert_eq!(g.see(0, 2, 1), 0);
        // Two policy instances interleave without false gaps.
        assert_eq!(g.see(7, 100, 1), 0);
        assert_eq!(g.see(0, 3, 1), 0);
        assert_eq!(g.see(7, 101, 1), 0);
        assert_eq!(g.see(7, 103, 1), 1);
        // The sim's world state counts steps: 10 a message.
        let mut w = GapCounter::default();
        assert_eq!(w.see(0, 10, 10), 0);
        assert_eq!(w.see(0, 20, 10), 0);
        assert_eq!(w.see(0, 50, 10), 2);
        // More writers than slots: the newcomer takes a slot, nobody counts a loss.
        for k in 10..20 {
            assert_eq!(g.see(k, 1, 1), 0);
        }
    }
}
