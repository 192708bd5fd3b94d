//! The policy server's loop on its ports: frames of the model's cameras, the arm and hand
//! states and `policy/request` in, `policy/chunk` out. It runs on the service lifecycle
//! ([`station_service::lifecycle`]): the model is loaded and warmed up before (configure), each
//! [`Lifecycle::process`] is one pass: sleep until a request or a frame arrives (one wait on all
//! of them, an iceoryx2 `WaitSet`; at most 10 ms, or until the fresh-frame wait of a pending
//! request ends), take in what arrived, answer a request whose frames are fresh, or encode
//! ahead.

use crate::model::ChunkModel;
use crate::server::PolicyServer;
use station_ipc::{Ipc, IpcError, Publisher, SliceSubscriber, Subscriber, WaitSet, Wakeup};
use station_msgs::{
    ActionChunk, ArmState, CameraFrameHeader, HandState, PolicyRequest, ServiceState, monotonic_ns,
};
use station_service::{Health, Lifecycle};
use std::time::Duration;

/// How a request waits for fresh frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSettings {
    /// A request is answered from frames exposed after it arrived, waiting at most this long
    /// (100 ms: 1.5 camera periods at 15 Hz), so a chunk starts from the freshest observation.
    pub fresh_frame_ns: u64,
    /// Encode the newest frames between requests, so a request finds the previous step's
    /// embeddings ready.
    pub pre_encode: bool,
}

impl Default for LoopSettings {
    fn default() -> Self {
        Self {
            fresh_frame_ns: 100_000_000,
            pre_encode: true,
        }
    }
}

/// The server's ports.
pub struct PolicyPorts {
    /// One per model camera, in the model's order.
    pub frames: Vec<SliceSubscriber<CameraFrameHeader>>,
    pub requests: Subscriber<PolicyRequest>,
    pub arm: Subscriber<ArmState>,
    pub hand: Subscriber<HandState>,
    pub chunks: Publisher<ActionChunk>,
}

impl PolicyPorts {
    /// Opens the ports; `cameras` are the model's cameras with the readers their frame topic is
    /// sized for (from the station file).
    pub fn open(ipc: &Ipc, cameras: &[(String, usize)]) -> Result<Self, IpcError> {
        let mut frames = Vec::with_capacity(cameras.len());
        for (camera, max_readers) in cameras {
            let topic = station_msgs::camera_frame(camera, *max_readers);
            frames.push(ipc.waiting_slice_subscriber(&topic)?);
        }
        Ok(Self {
            frames,
            requests: ipc.waiting_subscriber(&station_msgs::policy_request())?,
            arm: ipc.subscriber(&station_msgs::arm_state())?,
            hand: ipc.subscriber(&station_msgs::hand_state())?,
            chunks: ipc.publisher(&station_msgs::policy_chunk())?,
        })
    }
}

/// The server on its ports.
pub struct PolicyLoop<M: ChunkModel> {
    server: PolicyServer<M>,
    ports: PolicyPorts,
    settings: LoopSettings,
    /// A request waiting for fresh frames, and until when it waits.
    pending: Option<(PolicyRequest, u64)>,
    degraded: bool,
    wait: WaitSet,
}

/// The longest sleep of a pass: the heartbeat goes out at 10 Hz.
const IDLE_WAIT: Duration = Duration::from_millis(10);

impl<M: ChunkModel> PolicyLoop<M> {
    pub fn new(
        server: PolicyServer<M>,
        ports: PolicyPorts,
        settings: LoopSettings,
    ) -> Result<Self, IpcError> {
        Ok(Self {
            server,
            ports,
            settings,
            pending: None,
            degraded: false,
            wait: WaitSet::new()?,
        })
    }

    /// Sleeps until a request or a frame comes, at most [`IDLE_WAIT`] or until the pending
    /// request's fresh-frame wait ends.
    fn wait_for_inputs(&self) -> Result<(), IpcError> {
        let timeout = match self.pending {
            Some((_, deadline)) => {
                Duration::from_nanos(deadline.saturating_sub(monotonic_ns())).min(IDLE_WAIT)
            }
            None => IDLE_WAIT,
        };
        let mut inputs: Vec<&dyn Wakeup> = Vec::with_capacity(1 + self.ports.frames.len());
        inputs.push(&self.ports.requests);
        inputs.extend(self.ports.frames.iter().map(|f| f as &dyn Wakeup));
        self.wait.wait(&inputs, timeout)?;
        Ok(())
    }

    pub fn server(&self) -> &PolicyServer<M> {
        &self.server
    }

    /// Whether a request waits for fresh frames.
    pub fn is_waiting(&self) -> bool {
        self.pending.is_some()
    }

    /// Takes in the states and frames that arrived (after a long inference only the last two
    /// frames of a camera matter: the newest and the one a step before it).
    fn take_inputs(&mut self, health: &mut Health) -> Result<(), IpcError> {
        while let Some(s) = self.ports.arm.receive()? {
            self.server.on_arm_state(s.payload());
        }
        while let Some(s) = self.ports.hand.receive()? {
            self.server.on_hand_state(s.payload());
        }
        for (index, sub) in self.ports.frames.iter().enumerate() {
            let mut last = [None, None];
            while let Some(frame) = sub.receive()? {
                last = [last[1].take(), Some(frame)];
            }
            for frame in last.into_iter().flatten() {
                if let Err(e) = self
                    .server
                    .on_frame(index, frame.user_header(), frame.payload())
                {
                    health.error_fmt(format_args!("{e}"));
                }
            }
        }
        Ok(())
    }

    fn answer(&mut self, request: &PolicyRequest, health: &mut Health) {
        match self.server.answer(request) {
            Ok(chunk) => {
                health.record_iteration(chunk.total_ns, 0);
                if let Err(e) = self.ports.chunks.send(&chunk) {
                    health.error_fmt(format_args!(
                        "{}: cannot publish chunk {}: {e}",
                        self.ports.chunks.topic(),
                        chunk.seq
                    ));
                }
                health.set_publish_failures(self.ports.chunks.failures());
                if self.degraded {
                    self.degraded = false;
                    health.set_state(ServiceState::Active);
                }
            }
            Err(e) => {
                // The executor holds until an answer comes; the heartbeat says why.
                health.error_fmt(format_args!("request {}: {e}", request.seq));
                if !self.degraded {
                    self.degraded = true;
                    health.set_state(ServiceState::Degraded);
                }
            }
        }
    }
}

impl<M: ChunkModel> Lifecycle for PolicyLoop<M> {
    type Error = IpcError;

    fn process(&mut self, health: &mut Health) -> Result<(), IpcError> {
        self.wait_for_inputs()?;
        self.take_inputs(health)?;
        if let Some(request) = self.ports.requests.latest()?.map(|r| *r.payload()) {
            // A newer request replaces one still waiting: the executor wants the newest.
            self.pending = Some((request, monotonic_ns() + self.settings.fresh_frame_ns));
        }
        let now = monotonic_ns();
        match self.pending {
            Some((request, deadline))
                if self.server.has_frames_since(request.stamp_ns) || now >= deadline =>
            {
                self.pending = None;
                self.answer(&request, health);
            }
            Some(_) => {}
            None if self.settings.pre_encode => {
                if let Err(e) = self.server.encode_newest() {
                    health.error_fmt(format_args!("{e}"));
                }
            }
            None => {}
        }
        health.tick(monotonic_ns());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fake_model::FakeModel;
    use crate::server::ServerSettings;
    use station_ipc::SlicePublisher;
    use station_ipc::resources::ScratchDomain;
    use station_msgs::{HAND_ACTUATED, Heartbeat, PixelFormat, Pose};

    const CAMERAS: [&str; 3] = ["wrist_top", "wrist_bottom", "overhead"];
    const PERIOD: u64 = 1_000_000_000 / 15;

    /// The loop on a scratch domain, and the station's side of its topics.
    struct Rig {
        policy: PolicyLoop<FakeModel>,
        health: Health,
        beats: Subscriber<Heartbeat>,
        cameras: Vec<SlicePublisher<CameraFrameHeader>>,
        requests: Publisher<PolicyRequest>,
        arm: Publisher<ArmState>,
        hand: Publisher<HandState>,
        chunks: Subscriber<ActionChunk>,
        frame_seq: u64,
        _ipc: Ipc,
        _domain: ScratchDomain,
    }

    impl Rig {
        fn new(tag: &str, settings: LoopSettings) -> Self {
            let domain = ScratchDomain::new(tag);
            let ipc = Ipc::new("policy_loop_test", &domain.settings).unwrap();
            let beats = ipc
                .subscriber(&station_msgs::heartbeat("policy_loop_test"))
                .unwrap();
            let health = Health::new(&ipc, "policy_loop_test").unwrap();
            let topics: Vec<(String, usize)> = CAMERAS.iter().map(|c| (c.to_string(), 1)).collect();
            let ports = PolicyPorts::open(&ipc, &topics).unwrap();
            let server = PolicyServer::new(FakeModel::new(), ServerSettings::default()).unwrap();
            let cameras = CAMERAS
                .iter()
                .map(|c| {
                    ipc.slice_publisher(&station_msgs::camera_frame(c, 1), 12)
                        .unwrap()
                })
                .collect();
            Self {
                policy: PolicyLoop::new(server, ports, settings).unwrap(),
                health,
                beats,
                cameras,
                requests: ipc.publisher(&station_msgs::policy_request()).unwrap(),
                arm: ipc.publisher(&station_msgs::arm_state()).unwrap(),
                hand: ipc.publisher(&station_msgs::hand_state()).unwrap(),
                chunks: ipc.subscriber(&station_msgs::policy_chunk()).unwrap(),
                frame_seq: 0,
                _ipc: ipc,
                _domain: domain,
            }
        }

        /// One frame of every camera exposed at `exposure_ns`, and states stamped then.
        fn observe(&mut self, exposure_ns: u64) {
            self.frame_seq += 1;
            for camera in &self.cameras {
                let mut loan = camera.loan(12).unwrap();
                *loan.header_mut() = CameraFrameHeader {
                    seq: self.frame_seq,
                    exposure_ns,
                    publish_ns: exposure_ns,
                    width: 2,
                    height: 2,
                    stride: 6,
                    pixel_format: PixelFormat::Rgb8.code(),
                    ..Default::default()
                };
                loan.payload_mut().fill(self.frame_seq as u8);
                loan.send().unwrap();
            }
            self.arm
                .send(&ArmState {
                    stamp_ns: exposure_ns,
                    ee_in_base: Pose {
                        position_m: [0.4, 0.0, 0.5],
                        orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
                    },
                    ..Default::default()
                })
                .unwrap();
            self.hand
                .send(&HandState {
                    stamp_ns: exposure_ns,
                    actuated_rad: [0.25; HAND_ACTUATED],
                    ..Default::default()
                })
                .unwrap();
        }

        fn request(&self, seq: u64) -> PolicyRequest {
            let now = monotonic_ns();
            let request = PolicyRequest {
                seq,
                stamp_ns: now,
                first_action_ns: now + 10 * PERIOD,
                action_period_ns: PERIOD,
            };
            self.requests.send(&request).unwrap();
            request
        }

        fn process(&mut self, passes: usize) {
            for _ in 0..passes {
                self.policy.process(&mut self.health).unwrap();
            }
        }

        fn state(&mut self) -> ServiceState {
            self.health.tick(monotonic_ns() + 1_000_000_000);
            let beat = self.beats.latest().unwrap().expect("a heartbeat");
            ServiceState::from_code(beat.state).unwrap()
        }
    }

    #[test]
    fn a_request_waits_for_frames_exposed_after_it_and_is_answered_once() {
        let mut rig = Rig::new("policyloopfresh", LoopSettings::default());
        rig.observe(monotonic_ns() - PERIOD);
        rig.process(1);
        // Idle: the newest frames were encoded ahead of a request.
        assert_eq!(rig.policy.server().counters().encoded, 3);
        let request = rig.request(5);
        rig.process(2);
        assert!(rig.policy.is_waiting(), "the frames predate the request");
        assert!(rig.chunks.receive().unwrap().is_none());
        rig.observe(request.stamp_ns + 1);
        rig.process(1);
        assert!(!rig.policy.is_waiting());
        let chunk = *rig.chunks.receive().unwrap().expect("a chunk");
        assert_eq!(chunk.request_seq, 5);
        assert_eq!(chunk.observation_stamps_ns[1], request.stamp_ns + 1);
        rig.process(3);
        assert!(rig.chunks.receive().unwrap().is_none(), "answered once");
        assert_eq!(rig.policy.server().counters().answered, 1);
        assert_eq!(rig.health.iterations(), 1, "one chunk, one iteration");
    }

    #[test]
    fn a_request_is_answered_from_older_frames_after_the_fresh_frame_wait() {
        let settings = LoopSettings {
            fresh_frame_ns: 20_000_000,
            pre_encode: false,
        };
        let mut rig = Rig::new("policyloopstale", settings);
        rig.observe(monotonic_ns());
        rig.request(1);
        let start = std::time::Instant::now();
        while rig.policy.is_waiting() || start.elapsed() < Duration::from_millis(1) {
            rig.process(1);
            assert!(start.elapsed() < Duration::from_secs(2), "still waiting");
        }
        assert!(start.elapsed() >= Duration::from_millis(20));
        let chunk = *rig.chunks.receive().unwrap().expect("a chunk");
        assert_eq!(chunk.request_seq, 1);
        assert_eq!(
            rig.policy.server().counters().encoded,
            3,
            "nothing encoded ahead"
        );
    }

    #[test]
    fn a_failing_request_degrades_the_service_until_one_is_answered() {
        let settings = LoopSettings {
            fresh_frame_ns: 0,
            pre_encode: true,
        };
        let mut rig = Rig::new("policyloopdegraded", settings);
        rig.health.set_state(ServiceState::Active);
        // No frame and no state yet: the request fails and names the camera.
        rig.request(1);
        rig.process(1);
        assert_eq!(rig.state(), ServiceState::Degraded);
        assert!(rig.chunks.receive().unwrap().is_none());
        // `state()` took the last beat: a later one (past the 10 Hz schedule) carries the error.
        rig.health.tick(monotonic_ns() + 5_000_000_000);
        let beat = *rig.beats.latest().unwrap().expect("a heartbeat");
        assert!(
            beat.last_error
                .as_str()
                .starts_with("request 1: camera wrist_top: no frame yet"),
            "{}",
            beat.last_error
        );
        rig.observe(monotonic_ns());
        rig.request(2);
        rig.process(1);
        assert_eq!(rig.chunks.receive().unwrap().unwrap().request_seq, 2);
        assert_eq!(rig.state(), ServiceState::Active);
    }
}
