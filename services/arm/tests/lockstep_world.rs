//! The real [`ArmController`] in lock-step with the MuJoCo world, in one process: a small
//! `WorldBackend` serves the world's state as the hardware's and steps the world once per
//! commanded torque, so every tick is answered and a run is deterministic. Targets go over the
//! real `arm/target` topic (a scratch iceoryx2 domain), stamped in sim time, which is also the
//! controller's clock (the backend stamps states with it).
//!
//! Measured with MuJoCo's own `flange` site, not with our FK (which `kinematics_vs_mujoco` checks).

#![allow(clippy::needless_range_loop)]

use action_repr::pose_from_isometry;
use arm::backend::{Backend, BackendError};
use arm::{ArmController, ArmLoop, StepOutcome};
use arm_control::nalgebra::{Isometry3, Translation3, Vector3};
use arm_control::{ArmControlPipeline, PipelineConfig, Vector7, WorkspaceBox};
use sim::{Scene, World, WorldConfig};
use station_ipc::resources::ScratchDomain;
use station_ipc::{Ipc, Publisher, Subscriber};
use station_msgs::{ArmHardwareState, ArmState, ArmTarget, ArmTorqueCommand, ControlMode, Pose};
use station_service::Health;
use station_service::hardware::HardwareConfig;
use std::time::Duration;

/// The world as the controller's hardware, in lock-step: `next_state` is the world's state now,
/// `send_torque` hands the answer to the world and steps it.
struct WorldBackend {
    world: World,
    msg: ArmHardwareState,
    command_seq: u64,
    states: u64,
    /// States served that the controller did not answer before asking for the next one.
    unanswered: u64,
    waiting_answer: bool,
    previous_tau: [f64; 7],
    max_torque_step_nm: f64,
    /// Ticks after which the world had not applied the command answering its state, or braked.
    not_applied: u64,
}

/// Sim time 0 is this on the controller's clock (keeps every stamp well away from 0).
const CLOCK_OFFSET_NS: u64 = 1_000_000_000;
const TICK_NS: u64 = 1_000_000;

impl WorldBackend {
    fn new(seed: u64) -> Self {
        Self {
            world: World::new(WorldConfig {
                scene: Scene::Arm,
                seed,
            })
            .expect("arm scene loads"),
            msg: ArmHardwareState::default(),
            command_seq: 0,
            states: 0,
            unanswered: 0,
            waiting_answer: false,
            previous_tau: [0.0; 7],
            max_torque_step_nm: 0.0,
            not_applied: 0,
        }
    }

    fn now_ns(&self) -> u64 {
        CLOCK_OFFSET_NS + self.world.seq() * TICK_NS
    }

    fn flange(&self) -> Vector3<f64> {
        Vector3::from(self.world.site_pos("flange").expect("site flange"))
    }
}

impl Backend for WorldBackend {
    type State = ArmHardwareState;
    type Command = [f64; 7];

    fn name(&self) -> &'static str {
        "world"
    }

    fn next_state(&mut self, _timeout: Duration) -> Result<Option<ArmHardwareState>, BackendError> {
        if self.waiting_answer {
            self.unanswered += 1;
        }
        self.world.arm_state(&mut self.msg);
        self.states += 1;
        self.waiting_answer = true;
        Ok(Some(ArmHardwareState {
            stamp_ns: self.now_ns(),
            ..self.msg
        }))
    }

    fn send(&mut self, state: &ArmHardwareState, tau_nm: &[f64; 7]) -> Result<(), BackendError> {
        assert_eq!(
            state.seq,
            self.world.seq(),
            "the answer is for the world's present state"
        );
        for i in 0..7 {
            self.max_torque_step_nm = self
                .max_torque_step_nm
                .max((tau_nm[i] - self.previous_tau[i]).abs());
        }
        self.previous_tau = *tau_nm;
        self.command_seq += 1;
        self.world.command_arm(&ArmTorqueCommand {
            seq: self.command_seq,
            stamp_ns: state.stamp_ns,
            state_seq: state.seq,
            tau_nm: *tau_nm,
        });
        self.world.step().expect("the simulation stays stable");
        self.world.arm_state(&mut self.msg);
        if self.msg.applied_command_seq != self.command_seq
            || self.msg.mode != ControlMode::Tracking as u32
        {
            self.not_applied += 1;
        }
        self.waiting_answer = false;
        Ok(())
    }
}

/// Controller + world + the test's own ends of `arm/target` and `arm/state`.
struct Rig {
    controller: ArmLoop<WorldBackend>,
    health: Health,
    targets: Publisher<ArmTarget>,
    states: Subscriber<ArmState>,
    target_seq: u64,
    ticks: u64,
    start_pose: Isometry3<f64>,
    _ipc: Ipc,
    _domain: ScratchDomain,
}

impl Rig {
    fn new(tag: &str, seed: u64) -> Self {
        let domain = ScratchDomain::new(tag);
        let ipc = Ipc::new("arm_test", &domain.settings).expect("node");
        let targets = ipc
            .publisher(&station_msgs::arm_target())
            .expect("target publisher");
        let states = ipc
            .subscriber(&station_msgs::arm_state())
            .expect("state subscriber");
        let health = Health::new(&ipc, "arm").expect("health");
        let hardware = HardwareConfig {
            first_state_timeout: Duration::from_secs(1),
            state_timeout: Duration::from_secs(1),
            ..arm::HARDWARE
        };
        // As the arm service runs it: with the Coriolis term (the arm scene has no hand).
        let config = PipelineConfig {
            coriolis: Some(arm_control::PandaDynamics::default()),
            ..PipelineConfig::default()
        };
        let arm = ArmController::configure(&ipc, config).expect("arm ports");
        let controller = ArmLoop::configure(&ipc, WorldBackend::new(seed), arm, hardware)
            .and_then(|arm| arm.activated())
            .expect("controller starts on the world's first state");
        let start_pose = controller
            .controller()
            .pipeline()
            .kinematics()
            .tcp_in_base(&Vector7::from(controller.backend().world.arm_q()));
        Self {
            controller,
            health,
            targets,
            states,
            target_seq: 0,
            ticks: 0,
            start_pose,
            _ipc: ipc,
            _domain: domain,
        }
    }

    fn backend(&self) -> &WorldBackend {
        self.controller.backend()
    }

    fn pipeline(&self) -> &ArmControlPipeline {
        self.controller.controller().pipeline()
    }

    fn now_ns(&self) -> u64 {
        self.backend().now_ns()
    }

    fn flange(&self) -> Vector3<f64> {
        self.backend().flange()
    }

    /// Publishes a target stamped `stamp_ns` (sim time).
    fn send(&mut self, pose: Pose, stamp_ns: u64, stiffness_translation: f64) {
        self.target_seq += 1;
        self.targets
            .send(&ArmTarget {
                seq: self.target_seq,
                stamp_ns,
                ee_target_in_base: pose,
                stiffness_translation_n_per_m: stiffness_translation,
                stiffness_rotation_nm_per_rad: 0.0,
            })
            .expect("target sent");
    }

    /// A pose at `position` with the start orientation.
    fn pose_at(&self, position: Vector3<f64>) -> Pose {
        pose_from_isometry(&Isometry3::from_parts(
            Translation3::from(position),
            self.start_pose.rotation,
        ))
    }

    /// Whether a 15 Hz publisher (in sim time) sends on the tick starting now.
    fn is_15hz_tick(&self) -> bool {
        let k = self.backend().world.seq();
        k == 0 || (k * 15) / 1000 != ((k - 1) * 15) / 1000
    }

    /// One controller tick; returns the mode it reported.
    fn tick(&mut self) -> ControlMode {
        let outcome = self
            .controller
            .step(&mut self.health)
            .expect("controller step");
        self.ticks += 1;
        match outcome {
            StepOutcome::Commanded { mode } => mode,
            StepOutcome::NoState => {
                panic!("tick {}: no state from the lock-step backend", self.ticks)
            }
        }
    }

    /// The mode of the newest `arm/state` the controller published.
    fn published_mode(&self) -> ControlMode {
        let mut newest = None;
        while let Some(s) = self.states.receive().expect("arm/state") {
            newest = Some(*s.payload());
        }
        ControlMode::from_code(newest.expect("arm/state published").mode).expect("valid mode")
    }

    /// Every tick commanded, applied, and no torque step over the limit (checked at the end of
    /// each test).
    fn assert_loop_invariants(&self, what: &str) {
        let b = self.backend();
        // `start` reads one state to take over from (not answered: the world has not stepped, the
        // first tick gets the same state again); after it, one state and one answer per tick.
        assert_eq!(b.states, self.ticks + 1, "{what}: one state per tick");
        assert_eq!(b.command_seq, self.ticks, "{what}: every tick commanded");
        assert_eq!(
            b.unanswered, 1,
            "{what}: states left unanswered after the take-over one"
        );
        assert_eq!(
            b.not_applied, 0,
            "{what}: ticks whose command the world did not apply (or braked)"
        );
        assert_eq!(
            b.world.seq(),
            self.ticks,
            "{what}: the world stepped once per tick, zero missed"
        );
        assert!(
            b.max_torque_step_nm <= 1.0 + 1e-9,
            "{what}: torque step {} Nm > 1 Nm per tick",
            b.max_torque_step_nm
        );
    }
}

/// How far `p` lies outside the box (0 inside).
fn box_excursion(b: &WorkspaceBox, p: &Vector3<f64>) -> f64 {
    let (lo, hi) = (b.min_m(), b.max_m());
    (0..3)
        .map(|i| (lo[i] - p[i]).max(p[i] - hi[i]).max(0.0))
        .fold(0.0, f64::max)
}

// ------------------------------------------------------------------------------------------------
// 2. Step response
// ------------------------------------------------------------------------------------------------

struct StepFigures {
    overshoot_m: f64,
    settling_s: f64,
    final_error_m: f64,
    max_cross_axis_m: f64,
}

/// Holds 0.3 s, then sends `start + step` at 15 Hz for 3 s; figures relative to the first
/// stamp of the new target.
fn step_response(tag: &str, seed: u64, step: Vector3<f64>) -> StepFigures {
    let mut rig = Rig::new(tag, seed);
    let p0 = rig.flange();
    let start = rig.start_pose.translation.vector;
    let hold_ticks = 300;
    let run_ticks = 3000;
    let goal_flange = p0 + step;
    let direction = step.normalize();
    let (mut t0_ns, mut overshoot, mut cross, mut last_outside_ns) = (None, 0.0f64, 0.0f64, 0);
    for k in 0..hold_ticks + run_ticks {
        if rig.is_15hz_tick() {
            let now = rig.now_ns();
            if k < hold_ticks {
                let pose = rig.pose_at(start);
                rig.send(pose, now, 0.0);
            } else {
                t0_ns.get_or_insert(now);
                let pose = rig.pose_at(start + step);
                rig.send(pose, now, 0.0);
            }
        }
        let mode = rig.tick();
        // The hardware starts braked: the first state says so, the first command releases it.
        let expected = if k == 0 {
            ControlMode::Braked
        } else {
            ControlMode::Tracking
        };
        assert_eq!(mode, expected, "tick {k}");
        if k >= hold_ticks {
            let p = rig.flange();
            let along = (p - p0).dot(&direction);
            overshoot = overshoot.max(along - step.norm());
            cross = cross.max(((p - p0) - direction * along).norm());
            if (p - goal_flange).norm() > 0.002 {
                last_outside_ns = rig.now_ns();
            }
        }
    }
    rig.assert_loop_invariants(tag);
    let t0 = t0_ns.unwrap();
    StepFigures {
        overshoot_m: overshoot.max(0.0),
        settling_s: last_outside_ns.saturating_sub(t0) as f64 * 1e-9,
        final_error_m: (rig.flange() - goal_flange).norm(),
        max_cross_axis_m: cross,
    }
}

/// A 5 cm step is reached and settles within 2 mm, with bounded overshoot and settling time.
///
/// Where the bounds come from (docs/architecture.md section 6 defaults, the pipeline's defaults):
/// - The setpoint is played back one 15 Hz period late and interpolated, and the guard limits it
///   to 0.5 m/s: the 5 cm arrive as a ramp of T = 0.1 s.
/// - The law low-pass filters its target by 0.005 per tick: tau_f = 1 ms / -ln(0.995) = 0.1995 s.
///   After a ramp of length T, a first-order filter lags the goal by
///   A (tau_f / T)(e^(T / tau_f) - 1) e^(-t / tau_f) = 64.9 mm e^(-t / tau_f) (A = 50 mm, t from
///   the ramp's start). It is inside 2 mm at t = tau_f ln(64.9 / 2) = 0.69 s.
/// - The arm follows the filtered target as a spring K_t = 2000 N/m with damper D_t = 89 N s/m on
///   the Panda's Cartesian mass (a few kg: omega_n ~ 25 rad/s, zeta ~ 0.6-0.9). Following a slow
///   exponential it lags by about (D_t / K_t) v = 44.5 ms x v, 0.45 mm at v = 10 mm/s (t = 0.69 s),
///   and the error clip (1 cm) is never the binding limit at these speeds for more than the
///   first 100 ms. So the predicted settling time (last time outside 2 mm) is about 0.72 s.
/// - Overshoot: the filtered target approaches monotonically from below, so the arm overshoots
///   only by its own dynamic response to the filter's decaying velocity, well under a millimetre.
///
/// Asserted (with the measured values in the report): settling in [0.55 s, 0.95 s] (the lower
/// bound catches a missing filter, the upper allows ~30 % over the prediction), overshoot < 1 mm
/// (2 % of the step), final error < 0.5 mm after 3 s, cross-axis deviation < 2 mm.
/// Measured (seeds 1-3, steps +x, +y, -z): settling 0.806 / 0.738 / 0.739 s, overshoot 0 mm,
/// final error 0.034 / 0.011 / 0.024 mm, cross-axis 1.0 / 0.36 / 0.78 mm.
#[test]
fn a_5cm_step_settles_within_2mm_with_bounded_overshoot_and_settling_time() {
    for (n, step) in [
        Vector3::new(0.05, 0.0, 0.0),
        Vector3::new(0.0, 0.05, 0.0),
        Vector3::new(0.0, 0.0, -0.05),
    ]
    .into_iter()
    .enumerate()
    {
        let f = step_response(&format!("armstep{n}"), 1 + n as u64, step);
        eprintln!(
            "step {:?} m: overshoot {:.3} mm, settling (2 mm) {:.3} s, final error {:.3} mm, max cross-axis {:.3} mm",
            step.as_slice(),
            f.overshoot_m * 1e3,
            f.settling_s,
            f.final_error_m * 1e3,
            f.max_cross_axis_m * 1e3
        );
        assert!(
            f.final_error_m < 0.0005,
            "step {step:?}: final error {} m",
            f.final_error_m
        );
        assert!(
            f.overshoot_m < 0.001,
            "step {step:?}: overshoot {} m",
            f.overshoot_m
        );
        assert!(
            (0.55..=0.95).contains(&f.settling_s),
            "step {step:?}: settling time {} s",
            f.settling_s
        );
        assert!(
            f.max_cross_axis_m < 0.002,
            "step {step:?}: cross-axis deviation {} m",
            f.max_cross_axis_m
        );
    }
}

// ------------------------------------------------------------------------------------------------
// 3. Adversarial targets
// ------------------------------------------------------------------------------------------------

/// How far the measured flange may leave the workspace box. The guard keeps the *commanded*
/// target inside it, and the law's filter only takes convex combinations of in-box targets, so
/// the filtered target never leaves it either; what can leave is the arm itself, by its tracking
/// error when it arrives at a face: at the guard's 0.5 m/s (smoothed by the 0.2 s filter) the
/// damper-to-spring lag is D_t / K_t x v <= 44.5 ms x 0.25 m/s ~ 1.1 cm, and the clipped error
/// (1 cm) bounds the spring force, so 1 cm is the tolerance; measured excursions are far below.
const BOX_TOLERANCE_M: f64 = 0.01;

struct Adversary {
    max_excursion_m: f64,
    max_torque_step_nm: f64,
    ticks: u64,
}

/// Runs `ticks` ticks; before each, `send` may publish targets. Asserts the loop invariants and
/// the box at every tick.
fn adversarial(
    tag: &str,
    seed: u64,
    ticks: u64,
    mut send: impl FnMut(&mut Rig, u64),
) -> (Rig, Adversary) {
    let mut rig = Rig::new(tag, seed);
    let workspace = PipelineConfig::default().guard.workspace;
    let mut max_excursion = 0.0f64;
    for k in 0..ticks {
        send(&mut rig, k);
        rig.tick();
        let p = rig.flange();
        let excursion = box_excursion(&workspace, &p);
        max_excursion = max_excursion.max(excursion);
        assert!(
            excursion <= BOX_TOLERANCE_M,
            "{tag} tick {k}: flange {p} is {excursion} m outside the box"
        );
        assert!(
            rig.backend().max_torque_step_nm <= 1.0 + 1e-9,
            "{tag} tick {k}: torque step {}",
            rig.backend().max_torque_step_nm
        );
    }
    rig.assert_loop_invariants(tag);
    let figures = Adversary {
        max_excursion_m: max_excursion,
        max_torque_step_nm: rig.backend().max_torque_step_nm,
        ticks: rig.ticks,
    };
    eprintln!(
        "{tag}: {} ticks, all commanded; max torque step {:.6} Nm; max box excursion {:.3} mm",
        figures.ticks,
        figures.max_torque_step_nm,
        figures.max_excursion_m * 1e3
    );
    (rig, figures)
}

#[test]
fn targets_far_outside_the_workspace_keep_the_arm_in_its_box() {
    // Three far-off targets, 2 s each at 15 Hz: the guard clamps them to faces and corners
    // (some out of the arm's reach).
    let far = [
        Vector3::new(5.0, 0.0, 5.0),
        Vector3::new(0.4, -30.0, -2.0),
        Vector3::new(-5.0, 3.0, 0.4),
    ];
    let (rig, _) = adversarial("armadvfar", 11, 6000, |rig, k| {
        if rig.is_15hz_tick() {
            let pose = rig.pose_at(far[(k / 2000) as usize]);
            let now = rig.now_ns();
            rig.send(pose, now, 0.0);
        }
    });
    assert!(rig.pipeline().guard_counters().position_clamped > 0);
}

#[test]
fn nan_targets_are_refused_and_the_arm_holds() {
    let (rig, _) = adversarial("armadvnan", 12, 3000, |rig, k| {
        if rig.is_15hz_tick() {
            let now = rig.now_ns();
            let start = rig.start_pose.translation.vector;
            let mut pose = rig.pose_at(start);
            let mut stiffness = 0.0;
            match (k / 67) % 4 {
                0 => {} // a valid target now and then
                1 => pose.position_m[1] = f64::NAN,
                2 => pose.orientation_xyzw = [f64::NAN, 0.0, 0.0, 1.0],
                _ => stiffness = f64::INFINITY,
            }
            rig.send(pose, now, stiffness);
        }
    });
    let drift = (rig.flange() - Vector3::from(rig.start_pose.translation.vector)).norm();
    assert!(
        rig.controller.controller().rejected_targets() > 0,
        "NaN targets were refused"
    );
    assert!(
        drift < 0.002,
        "the arm held its pose through NaN targets: drift {drift} m"
    );
}

#[test]
fn a_one_metre_jump_is_limited_in_speed_and_kept_in_the_box() {
    let (rig, _) = adversarial("armadvjump", 13, 5000, |rig, k| {
        if rig.is_15hz_tick() {
            let start = rig.start_pose.translation.vector;
            // +1 m in y (clamped to the face y = 0.5), then -1 m (y = -0.5), then back to start.
            let offset = match k {
                0..500 => 0.0,
                500..2500 => 1.0,
                2500..4000 => -1.0,
                _ => 0.0,
            };
            let pose = rig.pose_at(start + Vector3::new(0.0, offset, 0.0));
            let now = rig.now_ns();
            rig.send(pose, now, 0.0);
        }
    });
    assert!(rig.pipeline().guard_counters().speed_limited > 0);
}

#[test]
fn a_10khz_flood_of_targets_costs_no_tick() {
    let mut rng = 0x0123_4567_89AB_CDEF_u64;
    let mut uniform = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let (rig, _) = adversarial("armadvflood", 14, 3000, |rig, _| {
        // Ten targets per 1 ms tick, 100 us apart, scattered over a 10 cm cube around the start.
        let start = rig.start_pose.translation.vector;
        let now = rig.now_ns();
        for j in 0..10 {
            let pose = rig.pose_at(start + Vector3::new(uniform(), uniform(), uniform()) * 0.1);
            rig.send(pose, now + j * 100_000, 0.0);
        }
    });
    assert_eq!(rig.target_seq, 30_000);
}

// ------------------------------------------------------------------------------------------------
// 4. Watchdog
// ------------------------------------------------------------------------------------------------

/// Targets move the arm 3 cm and keep it there for 1 s, then stop. Within 2 ticks of the 100 ms
/// timeout the controller reports Hold (step outcome and `arm/state`), and the arm holds the pose
/// it had: < 0.5 mm drift over the next 2 s.
#[test]
fn stale_targets_make_the_controller_hold_within_two_ticks_and_the_arm_holds_its_pose() {
    let mut rig = Rig::new("armwatchdog", 15);
    let start = rig.start_pose.translation.vector;
    let goal = start + Vector3::new(0.0, 0.03, 0.0);
    let timeout_ns = PipelineConfig::default().setpoints.watchdog_timeout_ns;
    let mut last_stamp = 0;
    for k in 0..2000 {
        if rig.is_15hz_tick() {
            let pose = rig.pose_at(goal);
            last_stamp = rig.now_ns();
            rig.send(pose, last_stamp, 0.0);
        }
        let mode = rig.tick();
        if k > 0 {
            assert_eq!(mode, ControlMode::Tracking, "tick {k}");
        }
    }
    // Targets stop. Find the first Hold.
    let mut hold_at = None;
    let mut held_pose = Vector3::zeros();
    for _ in 0..500 {
        let stamp = rig.now_ns();
        let mode = rig.tick();
        let published = rig.published_mode();
        assert_eq!(mode, published, "arm/state reports the step's mode");
        if mode == ControlMode::Hold {
            hold_at = Some(stamp);
            held_pose = rig.flange();
            break;
        }
        assert_eq!(mode, ControlMode::Tracking);
        assert!(
            stamp <= last_stamp + timeout_ns + 2 * TICK_NS,
            "still tracking {} ms after the last target",
            (stamp - last_stamp) / TICK_NS
        );
    }
    let hold_at = hold_at.expect("the controller went to Hold");
    let late_ticks = (hold_at - last_stamp - timeout_ns) / TICK_NS;
    eprintln!(
        "watchdog: Hold on the state {} ms after the last target ({} ticks after the timeout)",
        (hold_at - last_stamp) / TICK_NS,
        late_ticks
    );
    assert!(
        hold_at > last_stamp + timeout_ns && late_ticks <= 2,
        "Hold {late_ticks} ticks after the timeout"
    );
    assert!(
        (held_pose - goal).norm() < 0.002,
        "the arm had reached the last target: {held_pose} vs {goal}"
    );
    let mut drift = 0.0f64;
    for _ in 0..2000 {
        assert_eq!(rig.tick(), ControlMode::Hold);
        drift = drift.max((rig.flange() - held_pose).norm());
    }
    assert_eq!(rig.published_mode(), ControlMode::Hold);
    eprintln!("watchdog: max drift in 2 s of Hold {:.4} mm", drift * 1e3);
    assert!(drift < 0.0005, "the arm drifted {drift} m while holding");
    rig.assert_loop_invariants("watchdog");
}
