//! The policy server's state between requests: the last few frames of every camera (preprocessed,
//! with their embeddings once computed), the arm and hand state history, and the answer to a
//! request: the observation of the last `Ho` policy steps, one sample, one chunk.

use crate::history::StampedRing;
use crate::model::ChunkModel;
use action_repr::encode_state_row_pose;
use candle_core::Tensor;
use station_msgs::{
    ACTION_DIM, ActionChunk, ArmState, CHUNK_ACTIONS, CameraFrameHeader, HAND_ACTUATED, HandState,
    OBS_HORIZON, PolicyRequest, Pose, monotonic_ns,
};
use std::collections::VecDeque;

/// Frames kept per camera: the newest, the one a policy step before it, and one in flight.
const FRAMES_KEPT: usize = 4;
/// 1 kHz states for half a second: enough to reach back one policy step and a late frame.
const STATES_KEPT: usize = 512;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("camera {camera}: no frame yet")]
    NoFrame { camera: String },
    #[error("camera {camera}: newest frame is {age_ms} ms old (limit {limit_ms} ms)")]
    StaleFrame {
        camera: String,
        age_ms: u64,
        limit_ms: u64,
    },
    #[error("no arm state yet (arm/state)")]
    NoArmState,
    #[error("no hand state yet (hand/state)")]
    NoHandState,
    #[error("model: {0:#}")]
    Model(anyhow::Error),
    #[error("the checkpoint's {what} is {got}; this station's messages carry {expected}")]
    Shape {
        what: &'static str,
        got: usize,
        expected: usize,
    },
}

impl From<anyhow::Error> for ServeError {
    fn from(e: anyhow::Error) -> Self {
        ServeError::Model(e)
    }
}

impl From<candle_core::Error> for ServeError {
    fn from(e: candle_core::Error) -> Self {
        ServeError::Model(e.into())
    }
}

/// One received frame, preprocessed into the model's input.
struct Frame {
    seq: u64,
    exposure_ns: u64,
    pixels: Tensor,
    embedding: Option<Tensor>,
}

struct CameraFrames {
    name: String,
    frames: VecDeque<Frame>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServerSettings {
    pub instance: u64,
    /// A camera whose newest frame is older than this fails the request (the executor holds).
    pub max_frame_age_ns: u64,
    /// Mixed with the request's sequence number into the sampler's noise: two instances of one
    /// checkpoint with one seed answer a request identically.
    pub noise_seed: u64,
    /// The policy step (1 / 15 Hz) when a request does not say.
    pub default_period_ns: u64,
}

impl Default for ServerSettings {
    fn default() -> Self {
        Self {
            instance: 1,
            max_frame_age_ns: 500_000_000,
            noise_seed: 0,
            default_period_ns: 1_000_000_000 / 15,
        }
    }
}

/// Counters for the heartbeat and the tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServerCounters {
    pub frames: u64,
    /// Frames encoded, ahead of a request or during one.
    pub encoded: u64,
    /// Embeddings of earlier steps found ready when a request came.
    pub reused: u64,
    pub answered: u64,
}

pub struct PolicyServer<M: ChunkModel> {
    model: M,
    settings: ServerSettings,
    cameras: Vec<CameraFrames>,
    arm: StampedRing<Pose, STATES_KEPT>,
    hand: StampedRing<[f64; HAND_ACTUATED], STATES_KEPT>,
    counters: ServerCounters,
    chunk_seq: u64,
}

impl<M: ChunkModel> PolicyServer<M> {
    pub fn new(model: M, settings: ServerSettings) -> Result<Self, ServeError> {
        let spec = model.spec();
        for (what, got, expected) in [
            ("observation horizon", spec.obs_horizon, OBS_HORIZON),
            ("action dimension", spec.action_dim, ACTION_DIM),
        ] {
            if got != expected {
                return Err(ServeError::Shape {
                    what,
                    got,
                    expected,
                });
            }
        }
        // The published chunk is the model's from `first_action_row` on (a lerobot policy's
        // chunk starts at its oldest observation step); rows past the message's are not played,
        // as lerobot plays only its first `n_action_steps`. A chunk starting at row 0 must be
        // exactly the message's.
        let playable = spec.action_horizon.saturating_sub(spec.first_action_row);
        let fits = if spec.first_action_row == 0 {
            playable == CHUNK_ACTIONS
        } else {
            playable >= CHUNK_ACTIONS
        };
        if !fits {
            return Err(ServeError::Shape {
                what: if spec.first_action_row == 0 {
                    "action horizon"
                } else {
                    "action horizon past first_action_row"
                },
                got: playable,
                expected: CHUNK_ACTIONS,
            });
        }
        let cameras = model
            .spec()
            .cameras
            .iter()
            .map(|name| CameraFrames {
                name: name.clone(),
                frames: VecDeque::with_capacity(FRAMES_KEPT),
            })
            .collect();
        Ok(Self {
            model,
            settings,
            cameras,
            arm: StampedRing::new(Pose::default()),
            hand: StampedRing::new([0.0; HAND_ACTUATED]),
            counters: ServerCounters::default(),
            chunk_seq: 0,
        })
    }

    pub fn model(&self) -> &M {
        &self.model
    }

    pub fn counters(&self) -> ServerCounters {
        self.counters
    }

    pub fn camera_names(&self) -> impl Iterator<Item = &str> {
        self.cameras.iter().map(|c| c.name.as_str())
    }

    /// Takes a frame of camera `index` (in the model's order), read in place: the resize into
    /// the model input is the only copy of its pixels.
    pub fn on_frame(
        &mut self,
        index: usize,
        header: &CameraFrameHeader,
        pixels: &[u8],
    ) -> Result<(), ServeError> {
        let input = self.model.preprocess(header, pixels).map_err(|e| {
            ServeError::Model(e.context(format!("camera {}", self.cameras[index].name)))
        })?;
        let camera = &mut self.cameras[index];
        if camera.frames.len() == FRAMES_KEPT {
            camera.frames.pop_front();
        }
        camera.frames.push_back(Frame {
            seq: header.seq,
            exposure_ns: header.exposure_ns,
            pixels: input,
            embedding: None,
        });
        self.counters.frames += 1;
        Ok(())
    }

    /// Whether every camera has a frame exposed at or after `stamp_ns`.
    pub fn has_frames_since(&self, stamp_ns: u64) -> bool {
        self.cameras
            .iter()
            .all(|cam| cam.frames.back().is_some_and(|f| f.exposure_ns >= stamp_ns))
    }

    pub fn on_arm_state(&mut self, state: &ArmState) {
        self.arm.push(state.stamp_ns, state.ee_in_base);
    }

    pub fn on_hand_state(&mut self, state: &HandState) {
        self.hand.push(state.stamp_ns, state.actuated_rad);
    }

    /// Encodes the newest frame of every camera that has none yet (idle time between requests),
    /// so that at the next request the previous step's embeddings are ready. Returns how many.
    pub fn encode_newest(&mut self) -> Result<usize, ServeError> {
        let wanted: Vec<(usize, usize)> = self
            .cameras
            .iter()
            .enumerate()
            .filter_map(|(c, cam)| {
                let last = cam.frames.len().checked_sub(1)?;
                cam.frames[last].embedding.is_none().then_some((c, last))
            })
            .collect();
        self.encode(&wanted)?;
        Ok(wanted.len())
    }

    /// Embeds the listed (camera, frame) pairs in one batch.
    fn encode(&mut self, wanted: &[(usize, usize)]) -> Result<(), ServeError> {
        if wanted.is_empty() {
            return Ok(());
        }
        let inputs: Vec<&Tensor> = wanted
            .iter()
            .map(|&(c, f)| &self.cameras[c].frames[f].pixels)
            .collect();
        // One frame is passed as is; a batch is one concatenation of preprocessed inputs.
        let batch = if inputs.len() == 1 {
            inputs[0].clone()
        } else {
            Tensor::cat(&inputs, 0)?
        };
        let embeddings = self.model.encode(&batch)?;
        for (row, &(c, f)) in wanted.iter().enumerate() {
            self.cameras[c].frames[f].embedding = Some(embeddings.get(row)?);
        }
        self.counters.encoded += wanted.len() as u64;
        Ok(())
    }

    /// For each camera, the frames of the `Ho` policy steps, oldest first: the newest frame,
    /// and for each earlier step the frame whose exposure is nearest one period before. A camera
    /// that has not been up that long repeats its oldest frame (as Diffusion Policy pads).
    fn plan(&self, now_ns: u64, period_ns: u64) -> Result<[Vec<usize>; OBS_HORIZON], ServeError> {
        let mut plan: [Vec<usize>; OBS_HORIZON] = Default::default();
        for cam in &self.cameras {
            let newest = cam.frames.back().ok_or_else(|| ServeError::NoFrame {
                camera: cam.name.clone(),
            })?;
            let age = now_ns.saturating_sub(newest.exposure_ns);
            if age > self.settings.max_frame_age_ns {
                return Err(ServeError::StaleFrame {
                    camera: cam.name.clone(),
                    age_ms: age / 1_000_000,
                    limit_ms: self.settings.max_frame_age_ns / 1_000_000,
                });
            }
            let last = cam.frames.len() - 1;
            for (step, slot) in plan.iter_mut().enumerate() {
                let back = (OBS_HORIZON - 1 - step) as u64;
                let want = newest.exposure_ns.saturating_sub(back * period_ns);
                let best = (0..=last)
                    .min_by_key(|&i| (cam.frames[i].exposure_ns.abs_diff(want), last - i))
                    .unwrap_or(last);
                slot.push(best);
            }
        }
        Ok(plan)
    }

    /// Answers one request: observation, embeddings (reusing those computed before), one DDIM
    /// sample, the chunk. Failing requests are not answered; the executor holds.
    pub fn answer(&mut self, request: &PolicyRequest) -> Result<ActionChunk, ServeError> {
        let t0 = monotonic_ns();
        let period_ns = if request.action_period_ns > 0 {
            request.action_period_ns
        } else {
            self.settings.default_period_ns
        };
        let plan = self.plan(t0, period_ns)?;
        if self.arm.is_empty() {
            return Err(ServeError::NoArmState);
        }
        if self.hand.is_empty() {
            return Err(ServeError::NoHandState);
        }

        // Embeddings: encode only what is missing (normally the newest frame of each camera).
        let mut missing = Vec::new();
        for step in &plan {
            for (c, &f) in step.iter().enumerate() {
                if self.cameras[c].frames[f].embedding.is_none() {
                    if !missing.contains(&(c, f)) {
                        missing.push((c, f));
                    }
                } else if !missing.contains(&(c, f)) {
                    self.counters.reused += 1;
                }
            }
        }
        self.encode(&missing)?;
        let t_encoded = monotonic_ns();

        // Observation times: per step, the newest exposure over the cameras; states nearest them.
        let mut stamps = [0u64; OBS_HORIZON];
        let mut rows = Vec::with_capacity(OBS_HORIZON);
        for (step, frames) in plan.iter().enumerate() {
            let mut step_rows = Vec::with_capacity(frames.len());
            for (c, &f) in frames.iter().enumerate() {
                let frame = &self.cameras[c].frames[f];
                stamps[step] = stamps[step].max(frame.exposure_ns);
                // Set by `encode` above for every planned frame.
                step_rows.push(frame.embedding.clone().ok_or_else(|| {
                    ServeError::Model(anyhow::anyhow!("frame {} was not encoded", frame.seq))
                })?);
            }
            rows.push(Tensor::stack(&step_rows, 0)?);
        }
        let embeddings = Tensor::stack(&rows, 0)?;
        let (_, last_observed) = self
            .arm
            .nearest(stamps[OBS_HORIZON - 1])
            .ok_or(ServeError::NoArmState)?;
        // The pose the rows are in (the identity for a policy of absolute poses); the executor
        // decodes the chunk with it.
        let base = match self.model.spec().action_base {
            action_repr::ActionBase::Absolute => {
                action_repr::pose_from_isometry(&action_repr::nalgebra::Isometry3::identity())
            }
            action_repr::ActionBase::LastObserved | action_repr::ActionBase::FirstCommanded => {
                last_observed
            }
        };
        let mut state = Vec::with_capacity(OBS_HORIZON * ACTION_DIM);
        for &stamp in &stamps {
            let (_, pose) = self.arm.nearest(stamp).ok_or(ServeError::NoArmState)?;
            let (_, hand) = self.hand.nearest(stamp).ok_or(ServeError::NoHandState)?;
            let row = encode_state_row_pose(&base, &pose, &hand)
                .map_err(|e| ServeError::Model(anyhow::anyhow!("arm/state: {e}")))?;
            state.extend(row.iter().map(|&v| v as f32));
        }
        let device = self.model.device().clone();
        let dtype = embeddings.dtype();
        let state = Tensor::from_vec(state, (OBS_HORIZON, ACTION_DIM), &device)?;
        let noise = self.noise(request.seq, &device)?.to_dtype(dtype)?;
        let actions = self.model.sample(&embeddings, &state, &noise)?;
        let actions: Vec<Vec<f32>> = actions
            .to_dtype(candle_core::DType::F32)?
            .to_device(&candle_core::Device::Cpu)?
            .to_vec2()?;
        let t_done = monotonic_ns();

        self.chunk_seq += 1;
        let mut chunk = ActionChunk {
            seq: self.chunk_seq,
            stamp_ns: t_done,
            request_seq: request.seq,
            policy_instance: self.settings.instance,
            base_ee_in_base: base,
            observation_stamps_ns: stamps,
            first_action_ns: request.first_action_ns,
            action_period_ns: period_ns,
            encode_ns: t_encoded - t0,
            denoise_ns: t_done - t_encoded,
            total_ns: t_done - t0,
            ..Default::default()
        };
        let first = self.model.spec().first_action_row;
        for (dst, src) in chunk.actions.iter_mut().zip(actions.iter().skip(first)) {
            dst.copy_from_slice(&src[..ACTION_DIM]);
        }
        chunk.model_id.set(self.model.model_id());
        self.counters.answered += 1;
        Ok(chunk)
    }

    /// The sampler's initial noise for a request, reproducible from (seed, request): SplitMix64's
    /// stream is fixed on every platform and version, so two instances of one checkpoint answer
    /// one request identically (shadow divergence 0).
    fn noise(&self, request_seq: u64, device: &candle_core::Device) -> Result<Tensor, ServeError> {
        // The model's whole chunk (`action_horizon` rows; CHUNK_ACTIONS unless it starts before
        // the current frame). A longer draw starts with the same values.
        let rows = self.model.spec().action_horizon;
        let values = policy_model::checkpoint::seeded_normal(
            self.settings.noise_seed ^ request_seq.wrapping_mul(0x9E37_79B9_7F4A_7C15),
            rows * ACTION_DIM,
        );
        Ok(Tensor::from_vec(values, (1, rows, ACTION_DIM), device)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fake_model::FakeModel;
    use candle_core::Device;
    use station_msgs::PixelFormat;

    const PERIOD: u64 = 1_000_000_000 / 15;

    fn header(seq: u64, exposure_ns: u64) -> CameraFrameHeader {
        CameraFrameHeader {
            seq,
            exposure_ns,
            publish_ns: exposure_ns,
            source_start_ns: 0,
            width: 2,
            height: 2,
            stride: 6,
            pixel_format: PixelFormat::Rgb8.code(),
        }
    }

    fn pose(x: f64) -> Pose {
        Pose {
            position_m: [x, 0.0, 0.5],
            orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
        }
    }

    /// Frames of all three cameras every policy step, ending just now, and 1 kHz states whose
    /// x position is the time in ms since the first frame.
    fn fed_server(steps: u64) -> (PolicyServer<FakeModel>, u64) {
        fed_server_of(FakeModel::new(), steps)
    }

    fn fed_server_of(model: FakeModel, steps: u64) -> (PolicyServer<FakeModel>, u64) {
        let mut server = PolicyServer::new(model, ServerSettings::default()).unwrap();
        let now = monotonic_ns();
        let start = now - (steps - 1) * PERIOD;
        let mut t = start.saturating_sub(10_000_000);
        while t <= now {
            let x = (t as f64 - start as f64) / 1e6;
            server.on_arm_state(&ArmState {
                stamp_ns: t,
                ee_in_base: pose(x / 1000.0),
                ..Default::default()
            });
            server.on_hand_state(&HandState {
                stamp_ns: t,
                actuated_rad: [0.25; HAND_ACTUATED],
                ..Default::default()
            });
            t += 1_000_000;
        }
        for step in 0..steps {
            for c in 0..3 {
                let byte = (10 * step + c as u64) as u8;
                server
                    .on_frame(c, &header(step, start + step * PERIOD), &[byte; 12])
                    .unwrap();
            }
            // Idle time between frames: the newest frames get encoded ahead of a request.
            if step + 1 < steps {
                server.encode_newest().unwrap();
            }
        }
        (server, start)
    }

    fn request(seq: u64) -> PolicyRequest {
        PolicyRequest {
            seq,
            stamp_ns: monotonic_ns(),
            first_action_ns: monotonic_ns() + 10 * PERIOD,
            action_period_ns: PERIOD,
        }
    }

    #[test]
    fn only_the_newest_frames_are_encoded_at_a_request() {
        let (mut server, start) = fed_server(4);
        let before = server.model().encoded.get();
        assert_eq!(before, 9, "three steps encoded ahead, one per camera each");
        let chunk = server.answer(&request(1)).unwrap();
        assert_eq!(
            server.model().encoded.get() - before,
            3,
            "the newest frame of each camera"
        );
        assert_eq!(
            server.counters().reused,
            3,
            "the previous step's embeddings"
        );
        // Observation stamps: the newest step and the one a period before it.
        assert_eq!(
            chunk.observation_stamps_ns,
            [start + 2 * PERIOD, start + 3 * PERIOD]
        );
        // The embeddings used are those of frames 2 and 3 (first bytes 20..22 and 30..32): the
        // fake writes their sum (4 values each) into the last column.
        let expected: f32 = (20..23).chain(30..33).map(|b| 4.0 * b as f32).sum();
        assert_eq!(chunk.actions[0][ACTION_DIM - 1], expected);
    }

    #[test]
    fn the_chunk_is_relative_to_the_arm_pose_at_the_newest_observation() {
        let (mut server, start) = fed_server(3);
        let chunk = server.answer(&request(7)).unwrap();
        // The arm state nearest the newest exposure (x = its time in ms / 1000).
        let newest_ms = 2.0 * PERIOD as f64 / 1e6;
        let x = chunk.base_ee_in_base.position_m[0];
        assert!((x - newest_ms / 1000.0).abs() < 1.01e-3, "base x {x}");
        assert_eq!(chunk.request_seq, 7);
        assert_eq!(chunk.policy_instance, 1);
        assert!(chunk.first_action_ns > chunk.observation_stamps_ns[1]);
        assert_eq!(chunk.action_period_ns, PERIOD);
        // Row 0 = the newest state row: identity pose relative to itself, then the hand.
        let row = chunk.actions[0];
        let identity = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        for (got, want) in row[..9].iter().zip(identity) {
            assert!((f64::from(*got) - want).abs() < 1e-6, "{row:?}");
        }
        assert!(
            row[9..ACTION_DIM - 1]
                .iter()
                .all(|&v| (v - 0.25).abs() < 1e-6)
        );
        assert_eq!(chunk.actions[5][0], 5.0);
        let _ = start;
    }

    #[test]
    fn a_policy_of_absolute_poses_gets_absolute_state_rows_and_an_identity_base() {
        let mut model = FakeModel::new();
        model.spec.action_base = action_repr::ActionBase::Absolute;
        let (mut server, _) = fed_server_of(model, 3);
        let chunk = server.answer(&request(7)).unwrap();
        assert_eq!(chunk.base_ee_in_base.position_m, [0.0; 3]);
        assert_eq!(chunk.base_ee_in_base.orientation_xyzw, [0.0, 0.0, 0.0, 1.0]);
        // Row 0 = the newest state row: the arm's own pose in the base frame.
        let newest_ms = 2.0 * PERIOD as f64 / 1e6;
        let x = f64::from(chunk.actions[0][0]);
        assert!((x - newest_ms / 1000.0).abs() < 1.01e-3, "state x {x}");
    }

    #[test]
    fn a_stopped_camera_fails_the_request_and_names_the_camera() {
        let mut server = PolicyServer::new(FakeModel::new(), ServerSettings::default()).unwrap();
        let now = monotonic_ns();
        let old = now - 2_000_000_000;
        server.on_frame(0, &header(1, now), &[1; 12]).unwrap();
        server.on_frame(1, &header(1, old), &[1; 12]).unwrap();
        server.on_frame(2, &header(1, now), &[1; 12]).unwrap();
        let e = server.answer(&request(1)).unwrap_err().to_string();
        assert!(
            e.contains("camera wrist_bottom") && e.contains("ms old"),
            "{e}"
        );

        let empty = PolicyServer::new(FakeModel::new(), ServerSettings::default());
        let e = empty.unwrap().answer(&request(1)).unwrap_err().to_string();
        assert!(e.contains("camera wrist_top: no frame yet"), "{e}");
    }

    #[test]
    fn a_request_without_states_is_refused() {
        let mut server = PolicyServer::new(FakeModel::new(), ServerSettings::default()).unwrap();
        let now = monotonic_ns();
        for c in 0..3 {
            server.on_frame(c, &header(1, now), &[1; 12]).unwrap();
        }
        let e = server.answer(&request(1)).unwrap_err().to_string();
        assert!(e.contains("no arm state"), "{e}");
    }

    #[test]
    fn a_checkpoint_with_another_chunk_shape_is_refused() {
        let mut model = FakeModel::new();
        model.spec.action_horizon = 32;
        let e = PolicyServer::new(model, ServerSettings::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("action horizon is 32") && e.contains("48"),
            "{e}"
        );
    }

    /// A lerobot policy's chunk starts at its oldest observation step: the published chunk is the
    /// model's from `first_action_row` on, row 0 the newest frame's action.
    #[test]
    fn the_chunk_is_played_from_first_action_row() {
        let (mut server, _) = fed_server(4);
        server.model.spec.action_horizon = 64;
        server.model.spec.first_action_row = 1;
        let chunk = server.answer(&request(1)).unwrap();
        // The fake's row i is the newest state row + i; that row's x is 0 (relative to itself).
        assert_eq!(chunk.actions[0][0], 1.0);
        assert_eq!(chunk.actions[5][0], 6.0);
        assert_eq!(chunk.actions[CHUNK_ACTIONS - 1][0], CHUNK_ACTIONS as f32);

        let mut model = FakeModel::new();
        model.spec.action_horizon = 48;
        model.spec.first_action_row = 1;
        let e = PolicyServer::new(model, ServerSettings::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("past first_action_row is 47") && e.contains("48"),
            "{e}"
        );
    }

    #[test]
    fn noise_is_reproducible_per_request_and_differs_between_requests() {
        let server = PolicyServer::new(FakeModel::new(), ServerSettings::default()).unwrap();
        let noise = |request: u64| -> Vec<f32> {
            let t = server.noise(request, &Device::Cpu).unwrap();
            t.flatten_all().unwrap().to_vec1().unwrap()
        };
        let (a, b, c) = (noise(3), noise(3), noise(4));
        assert_eq!(a, b);
        assert_ne!(a, c);
        let mean = a.iter().sum::<f32>() / a.len() as f32;
        let var = a.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / a.len() as f32;
        assert!(
            mean.abs() < 0.1 && (var - 1.0).abs() < 0.15,
            "mean {mean} var {var}"
        );
    }
}
