//! The teleop process: its ports, its sources and its loop on the station's service runtime.

use crate::core::{CoreConfig, FingerRetarget, Notice, RobotView, TeleopCore};
use crate::glove::{GloveReceiver, GloveReplay, GloveSource};
use crate::input::{InputSource, OperatorInput, SourceError};
use crate::retarget::StationRetargeter;
use crate::script::ScriptedSource;
use crate::spacemouse::SpaceMouseSource;
use crate::vision_pro::VisionProSource;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use station_config::{FingerInput, ScriptClock, TeleopSpec, WristInput};
use station_ipc::{Ipc, IpcError, Publisher, Subscriber};
use station_msgs::{
    ArmState, ArmTarget, EpisodeEvent, EpisodeKind, FixedStr, HandState, HandTarget,
    RecorderStatus, SimWorldState, StagedFailure, TeleopCommand, monotonic_ns,
};
use station_rt::PeriodicTimer;
use station_service::{Health, Lifecycle};
use std::time::Duration;
use teleop_mapping::{SpaceMouseConfig, SpeedLimit, WristConfig};

/// How long activation waits for the arm's first state.
const FIRST_ARM_STATE: Duration = Duration::from_secs(10);

#[derive(Debug, thiserror::Error)]
pub enum TeleopError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("teleop: {0}")]
    Source(#[from] SourceError),
    #[error("teleop: {0}")]
    Setup(String),
}

pub struct Teleop {
    spec: TeleopSpec,
    commands: Publisher<TeleopCommand>,
    events: Publisher<EpisodeEvent>,
    arm_state: Subscriber<ArmState>,
    arm_target: Subscriber<ArmTarget>,
    hand_state: Subscriber<HandState>,
    hand_target: Subscriber<HandTarget>,
    recorder: Subscriber<RecorderStatus>,
    /// The sim's world state, for a script on the sim's clock.
    sim_clock: Option<Subscriber<SimWorldState>>,
    sources: Vec<Box<dyn InputSource>>,
    retarget: Option<Box<dyn FingerRetarget>>,
    core: TeleopCore,
    input: OperatorInput,
    robot: RobotView,
    timer: PeriodicTimer,
    event_seq: u64,
}

/// The core's settings from the station file.
pub fn core_config(spec: &TeleopSpec) -> CoreConfig {
    let limit = SpeedLimit {
        linear_m_s: spec.max_linear_m_s,
        angular_rad_s: spec.max_angular_rad_s,
    };
    let m = &spec.spacemouse;
    let mut device_to_base = Matrix3::zeros();
    for (base, (device, sign)) in m.axes.iter().enumerate() {
        device_to_base[(base, *device)] = *sign;
    }
    CoreConfig {
        clutch: spec.clutch,
        clutch_button: spec.clutch_button,
        episode_button: spec.episode_button,
        success_button: spec.success_button,
        failure_button: spec.failure_button,
        discard_button: spec.discard_button,
        input_timeout_ns: spec.input_timeout.as_nanos() as u64,
        limit,
        spacemouse: SpaceMouseConfig {
            deadband: m.deadband,
            full_scale: m.full_scale,
            device_to_base,
            limit: SpeedLimit {
                linear_m_s: m.linear_m_s,
                angular_rad_s: m.angular_rad_s,
            },
        },
        wrist: WristConfig {
            operator_to_base: UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                spec.vision_pro.yaw_deg.to_radians(),
            ),
            translation_scale: spec.vision_pro.translation_scale,
            limit,
        },
    }
}

impl Teleop {
    /// Opens the ports and the sources the station file names (configure). A SpaceMouse whose
    /// daemon is not up yet is no error: it is connected when it comes.
    pub fn configure(ipc: &Ipc, spec: &TeleopSpec) -> Result<Self, TeleopError> {
        let mut sources: Vec<Box<dyn InputSource>> = Vec::new();
        let scripted = spec.wrist == WristInput::Scripted || spec.fingers == FingerInput::Scripted;
        if scripted {
            let file = spec.scripted.file.as_ref().ok_or_else(|| {
                TeleopError::Setup(
                    "a scripted operator needs [service.teleop.scripted] file".into(),
                )
            })?;
            sources.push(Box::new(ScriptedSource::load_on(
                file,
                spec.scripted.looped,
                spec.scripted.clock,
            )?));
        }
        if spec.wrist == WristInput::Spacemouse {
            sources.push(Box::new(SpaceMouseSource::new(
                spec.spacemouse.socket.clone(),
            )));
        }
        if spec.fingers == FingerInput::Glove {
            let glove = match &spec.glove.replay {
                Some(file) => GloveSource::Replay(GloveReplay::load(file, spec.glove.replay_loop)?),
                None => {
                    let rx = GloveReceiver::bind(&spec.glove.listen)?;
                    eprintln!("teleop: glove: listening on {}", rx.address());
                    GloveSource::Live(rx)
                }
            };
            sources.push(Box::new(glove));
        }
        if spec.wrist == WristInput::VisionPro || spec.fingers == FingerInput::VisionPro {
            sources.push(Box::new(VisionProSource::connect(
                &spec.vision_pro,
                spec.input_timeout,
            )));
        }
        // The station file checked that keypoint fingers have a config and that it exists.
        let retarget: Option<Box<dyn FingerRetarget>> = match &spec.retarget {
            Some(path) => Some(Box::new(
                StationRetargeter::load(path, spec.hand_axes)
                    .map_err(|e| TeleopError::Setup(format!("[service.teleop] retarget: {e}")))?,
            )),
            None => None,
        };
        Ok(Self {
            spec: spec.clone(),
            commands: ipc.publisher(&station_msgs::teleop_command())?,
            events: ipc.publisher(&station_msgs::episode_event())?,
            arm_state: ipc.subscriber(&station_msgs::arm_state())?,
            arm_target: ipc.subscriber(&station_msgs::arm_target())?,
            hand_state: ipc.subscriber(&station_msgs::hand_state())?,
            hand_target: ipc.subscriber(&station_msgs::hand_target())?,
            recorder: ipc.subscriber(&station_msgs::recorder_status())?,
            sim_clock: if scripted && spec.scripted.clock == ScriptClock::Sim {
                Some(ipc.subscriber(&station_msgs::sim_world_state())?)
            } else {
                None
            },
            sources,
            retarget,
            core: TeleopCore::new(core_config(spec)),
            input: OperatorInput::default(),
            robot: RobotView::default(),
            timer: PeriodicTimer::new(period(spec)),
            event_seq: 0,
        })
    }

    fn read_robot(&mut self) -> Result<(), TeleopError> {
        if let Some(s) = self.arm_state.latest()?
            && let Ok(p) = action_repr::isometry_from_pose(&s.ee_in_base)
        {
            self.robot.ee_measured = Some(p);
        }
        if let Some(t) = self.arm_target.latest()?
            && let Ok(p) = action_repr::isometry_from_pose(&t.ee_target_in_base)
        {
            self.robot.ee_target = Some(p);
        }
        if let Some(s) = self.hand_state.latest()? {
            self.robot.hand_measured = Some(s.actuated_rad);
        }
        if let Some(t) = self.hand_target.latest()? {
            self.robot.hand_target = Some(t.actuated_rad);
        }
        if let Some(r) = self.recorder.latest()? {
            self.robot.recording = Some(r.recording != 0);
        }
        Ok(())
    }

    fn send_event(&mut self, kind: station_msgs::EpisodeEventKind, now_ns: u64) {
        self.event_seq += 1;
        let mut e = EpisodeEvent {
            seq: self.event_seq,
            stamp_ns: now_ns,
            kind: kind as u32,
            ..Default::default()
        };
        if kind == station_msgs::EpisodeEventKind::Start {
            // A session staging failures records self-corrections, each with its failure.
            e.episode_kind = if self.spec.staged_failure == StagedFailure::None {
                EpisodeKind::Demonstration
            } else {
                EpisodeKind::SelfCorrection
            } as u32;
            e.staged_failure = self.spec.staged_failure as u32;
            e.task = FixedStr::new(&self.spec.task);
            e.operator = FixedStr::new(&self.spec.operator);
        } else {
            e.note = FixedStr::new("teleop button");
        }
        if self.events.send(&e).is_ok() {
            eprintln!("teleop: episode {} (button)", kind.label());
        }
    }
}

impl Lifecycle for Teleop {
    type Error = TeleopError;

    fn target_rate_hz(&self) -> f64 {
        self.spec.rate_hz
    }

    /// Waits for the arm's pose: the command starts where the arm is.
    fn activate(&mut self, health: &mut Health) -> Result<(), TeleopError> {
        let deadline = monotonic_ns() + FIRST_ARM_STATE.as_nanos() as u64;
        while self.robot.ee_measured.is_none() {
            self.read_robot()?;
            let now = monotonic_ns();
            if now > deadline {
                return Err(TeleopError::Setup(format!(
                    "no arm/state within {} s: the command starts from the arm's pose",
                    FIRST_ARM_STATE.as_secs()
                )));
            }
            if station_ipc::shutdown::requested() {
                return Ok(());
            }
            health.tick(now);
            std::thread::sleep(Duration::from_millis(5));
        }
        self.timer = PeriodicTimer::new(period(&self.spec));
        Ok(())
    }

    fn process(&mut self, health: &mut Health) -> Result<(), TeleopError> {
        let tick = self.timer.wait();
        if tick.interrupted {
            return Ok(());
        }
        let started = monotonic_ns();
        self.read_robot()?;
        // The sim's step is its time in ms.
        let sim_ns = match &self.sim_clock {
            Some(sub) => sub.latest()?.map(|w| w.seq * 1_000_000),
            None => None,
        };
        for source in &mut self.sources {
            if let Some(t) = sim_ns {
                source.sim_time(t);
            }
            if let Err(e) = source.poll(started, &mut self.input) {
                health.error_fmt(format_args!("{e}"));
            }
        }
        let retarget: Option<&mut dyn FingerRetarget> = match &mut self.retarget {
            Some(r) => Some(r.as_mut()),
            None => None,
        };
        if let Some(step) = self.core.step(started, &self.input, &self.robot, retarget) {
            for n in step.notices.iter().flatten() {
                match n {
                    Notice::WristStale => health.error_fmt(format_args!(
                        "{}: no wrist input for {} ms; the arm holds",
                        self.spec.wrist.name(),
                        self.spec.input_timeout.as_millis()
                    )),
                    Notice::FingersStale => health.error_fmt(format_args!(
                        "{}: no finger input for {} ms; the hand holds",
                        self.spec.fingers.name(),
                        self.spec.input_timeout.as_millis()
                    )),
                    Notice::Retarget(e) => {
                        health.error_fmt(format_args!("retargeting: {e}; the hand holds"))
                    }
                }
            }
            // A failed send is counted by the publisher and reported in the heartbeat below.
            let _ = self.commands.send(&step.command);
            for kind in step.events.into_iter().flatten() {
                self.send_event(kind, started);
            }
        }
        health.set_publish_failures(self.commands.failures() + self.events.failures());
        health.record_iteration(monotonic_ns() - started, tick.lateness_ns);
        health.tick(monotonic_ns());
        Ok(())
    }
}

/// The command period of `rate_hz`.
fn period(spec: &TeleopSpec) -> Duration {
    Duration::from_secs_f64(1.0 / spec.rate_hz)
}
