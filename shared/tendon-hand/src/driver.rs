//! The hand on its servo bus: start-up (servos found, current-based position mode, goal
//! currents, goal = present position, then torque on), one feedback read and one goal write
//! per cycle at a fixed rate, limits, and the torque off on shutdown, on drop and on any bus
//! error. Buffers are sized at start: a cycle allocates nothing.

use crate::bus::{BusError, ServoBus, ServoFault};
use crate::control_table::{
    self, CURRENT_BASED_POSITION_MODE, FEEDBACK_LEN, FEEDBACK_START, GOAL_CURRENT, GOAL_POSITION,
    HardwareErrors, OPERATING_MODE, RETURN_DELAY_TIME, TORQUE_ENABLE,
};
use crate::hand_file::{HandFileError, HandModel};
use crate::kinematics::TendonKinematics;
use crate::slack::SlackCompensation;
use station_msgs::HAND_ACTUATED;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Where the servos are and how fast to cycle them.
#[derive(Debug, Clone, PartialEq)]
pub struct BusConfig {
    /// The serial device (a USB-RS485 adapter: `/dev/ttyUSB0`, or a `/dev/serial/by-id/` link).
    pub port: PathBuf,
    pub baud_rate: u32,
    /// Feedback reads and goal writes per second.
    pub rate_hz: f64,
}

/// How long a start-up sync read may take for all servos.
const STARTUP_READ: Duration = Duration::from_millis(200);

#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error(transparent)]
    HandFile(#[from] HandFileError),
    #[error("cannot open the servo bus {port} at {baud_rate} baud: {source}")]
    Open {
        port: PathBuf,
        baud_rate: u32,
        source: std::io::Error,
    },
    /// A servo's fault, then where it sits in the hand (errors are cut short in a heartbeat:
    /// the id and the fault come first).
    #[error("servo {id}: {fault} ({role})")]
    Servo {
        id: u8,
        fault: ServoFault,
        role: String,
    },
    #[error("servo bus {port}: {source}")]
    Bus { port: PathBuf, source: BusError },
    #[error(
        "servo {id} is at {count} counts, outside its position limits {min}..{max} ({role}): move the finger into range by hand, or check zero_count in {file}"
    )]
    OutOfRange {
        id: u8,
        count: i32,
        min: i32,
        max: i32,
        role: String,
        file: PathBuf,
    },
    #[error("servo {id} did not turn its torque on ({role})")]
    TorqueNotEnabled { id: u8, role: String },
    #[error(
        "a bus cycle of {servos} servos at {baud_rate} baud takes about {cycle_us} us, longer than the {period_us} us of {rate_hz} Hz: lower the rate or raise the baud rate"
    )]
    TooFast {
        servos: usize,
        baud_rate: u32,
        cycle_us: u64,
        period_us: u64,
        rate_hz: f64,
    },
    #[error("the hand's torque is off after an earlier error; restart the driver")]
    TorqueOff,
}

/// The joint state the servos' feedback gives.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HandFeedback {
    pub q_rad: [f64; HAND_ACTUATED],
    pub dq_rad_s: [f64; HAND_ACTUATED],
}

/// The real hand, torque on from [`TendonHand::open`] until [`TendonHand::shutdown`], drop or
/// the first bus error.
pub struct TendonHand {
    bus: ServoBus,
    port: PathBuf,
    model: HandModel,
    kinematics: TendonKinematics,
    slack: SlackCompensation,
    ids: Vec<u8>,
    /// Per servo, for errors.
    roles: Vec<String>,
    present_count: Vec<i32>,
    present_velocity: Vec<i32>,
    present_current: Vec<i16>,
    goal_count: Vec<i32>,
    goal_current: Vec<u16>,
    current_clamped: Vec<bool>,
    position_clamps: Vec<u64>,
    servo_rad: Vec<f64>,
    tendon_mm: Vec<f64>,
    torque_on: bool,
    period: Duration,
    next_tick: Option<Instant>,
    overruns: u64,
}

impl TendonHand {
    /// Opens the bus and takes the hand over where it stands: every servo answers, none reports
    /// a hardware error, each is in current-based position mode with a goal current that keeps
    /// every joint within `joint_torque_limit_nm` (and the servo within its own current limit),
    /// each sits within its position limits, its goal is set to where it is, and only then is
    /// the torque turned on (so nothing jumps).
    pub fn open(
        model: HandModel,
        config: &BusConfig,
        joint_torque_limit_nm: &[f64; HAND_ACTUATED],
    ) -> Result<Self, DriverError> {
        let kinematics = TendonKinematics::new(&model)?;
        let n = model.servos.len();
        let bus = ServoBus::open(&config.port, config.baud_rate, n).map_err(|source| {
            DriverError::Open {
                port: config.port.clone(),
                baud_rate: config.baud_rate,
                source,
            }
        })?;
        let mut hand = Self {
            bus,
            port: config.port.clone(),
            slack: SlackCompensation::new(&model),
            ids: model.servos.iter().map(|s| s.id).collect(),
            roles: (0..n).map(|s| model.servo_role(s)).collect(),
            present_count: vec![0; n],
            present_velocity: vec![0; n],
            present_current: vec![0; n],
            goal_count: vec![0; n],
            goal_current: vec![0; n],
            current_clamped: vec![false; n],
            position_clamps: vec![0; n],
            servo_rad: vec![0.0; n],
            tendon_mm: vec![0.0; kinematics.tendons()],
            kinematics,
            model,
            torque_on: false,
            period: Duration::from_secs_f64(1.0 / config.rate_hz),
            next_tick: None,
            overruns: 0,
        };
        // From here on a failure drops `hand`, which turns the torque off.
        hand.start(config, joint_torque_limit_nm)?;
        Ok(hand)
    }

    fn start(
        &mut self,
        config: &BusConfig,
        joint_torque_limit_nm: &[f64; HAND_ACTUATED],
    ) -> Result<(), DriverError> {
        let n = self.ids.len();
        // Return delay (9), drive mode (10), operating mode (11): each servo answers.
        let mut return_delay_us = 0u64;
        let mut wrong_mode = vec![false; n];
        let deadline = Instant::now() + STARTUP_READ;
        let ids = self.ids.clone();
        self.bus
            .sync_read(&ids, RETURN_DELAY_TIME, 3, deadline, |k, b| {
                return_delay_us += 2 * u64::from(b[0]);
                wrong_mode[k] = b[2] != CURRENT_BASED_POSITION_MODE;
            })
            .map_err(|e| self.error(e))?;
        self.check_cycle_fits(config, return_delay_us)?;
        // Torque enable (64) .. hardware error status (70): a servo in error needs a reboot.
        let mut in_error = None;
        self.bus
            .sync_read(
                &ids,
                TORQUE_ENABLE,
                7,
                Instant::now() + STARTUP_READ,
                |k, b| {
                    if b[6] != 0 && in_error.is_none() {
                        in_error = Some((k, b[6]));
                    }
                },
            )
            .map_err(|e| self.error(e))?;
        if let Some((k, status)) = in_error {
            return Err(self.servo_error(k, ServoFault::Hardware(HardwareErrors(status))));
        }
        // The operating mode is in EEPROM: only with the torque off, only where it differs.
        self.torque_off().map_err(|e| self.error(e))?;
        for k in (0..n).filter(|&k| wrong_mode[k]) {
            self.bus
                .write_u8(ids[k], OPERATING_MODE, CURRENT_BASED_POSITION_MODE)
                .map_err(|e| self.error(e))?;
        }
        self.set_goal_currents(joint_torque_limit_nm);
        let goal_current = self.goal_current.clone();
        self.bus
            .sync_write(&ids, GOAL_CURRENT, |k| goal_current[k].to_le_bytes())
            .map_err(|e| self.error(e))?;
        // Where the hand stands: within the limits, and the goal there, before the torque.
        self.read_feedback(Instant::now() + STARTUP_READ)
            .map_err(|e| self.error(e))?;
        for (k, s) in self.model.servos.iter().enumerate() {
            let count = self.present_count[k];
            if !(s.min_count..=s.max_count).contains(&count) {
                return Err(DriverError::OutOfRange {
                    id: s.id,
                    count,
                    min: s.min_count,
                    max: s.max_count,
                    role: self.roles[k].clone(),
                    file: self.model.file.clone(),
                });
            }
        }
        self.goal_count.copy_from_slice(&self.present_count);
        self.update_servo_angles();
        self.slack.reset(&self.servo_rad);
        let goal_count = self.goal_count.clone();
        self.bus
            .sync_write(&ids, GOAL_POSITION, |k| goal_count[k].to_le_bytes())
            .map_err(|e| self.error(e))?;
        self.bus
            .sync_write(&ids, TORQUE_ENABLE, |_| [1])
            .map_err(|e| self.error(e))?;
        self.torque_on = true;
        let mut off = None;
        self.bus
            .sync_read(
                &ids,
                TORQUE_ENABLE,
                1,
                Instant::now() + STARTUP_READ,
                |k, b| {
                    if b[0] != 1 && off.is_none() {
                        off = Some(k);
                    }
                },
            )
            .map_err(|e| self.error(e))?;
        if let Some(k) = off {
            return Err(DriverError::TorqueNotEnabled {
                id: self.ids[k],
                role: self.roles[k].clone(),
            });
        }
        Ok(())
    }

    /// One cycle's bytes: the sync read and its replies, the sync write, each servo's return
    /// delay; 10 bits a byte.
    fn check_cycle_fits(
        &self,
        config: &BusConfig,
        return_delay_us: u64,
    ) -> Result<(), DriverError> {
        let n = self.ids.len() as u64;
        let bytes = (14 + n) + n * (11 + u64::from(FEEDBACK_LEN)) + (14 + 5 * n);
        let cycle_us = bytes * 10 * 1_000_000 / u64::from(config.baud_rate) + return_delay_us;
        let period_us = self.period.as_micros() as u64;
        if cycle_us >= period_us {
            return Err(DriverError::TooFast {
                servos: self.ids.len(),
                baud_rate: config.baud_rate,
                cycle_us,
                period_us,
                rate_hz: config.rate_hz,
            });
        }
        Ok(())
    }

    /// Goal current per servo: the law's joint torque limits through the tendons, at most the
    /// servo's own current limit (clamped and remembered).
    fn set_goal_currents(&mut self, joint_torque_limit_nm: &[f64; HAND_ACTUATED]) {
        let units = &self.model.units;
        let torque = self
            .kinematics
            .servo_torque_limits_nm(joint_torque_limit_nm);
        for (k, s) in self.model.servos.iter().enumerate() {
            let wanted_ma = torque[k] / units.torque_constant_nm_per_a * 1000.0;
            self.current_clamped[k] = wanted_ma > s.current_limit_ma;
            let ma = wanted_ma.min(s.current_limit_ma);
            self.goal_current[k] = (ma / units.current_unit_ma).floor().clamp(0.0, 32767.0) as u16;
        }
    }

    /// Sleeps until the next cycle is due (a late cycle restarts the schedule and is counted).
    pub fn wait_for_cycle(&mut self) {
        let now = Instant::now();
        let due = match self.next_tick {
            Some(due) if due > now => {
                std::thread::sleep(due - now);
                due
            }
            Some(due) if now - due > self.period => {
                self.overruns += 1;
                now
            }
            Some(due) => due,
            None => now,
        };
        self.next_tick = Some(due + self.period);
    }

    /// Reads every servo's current, velocity and position (all replies due by `timeout`) and
    /// returns the joint angles and velocities they give. A bus error turns the torque off.
    pub fn read(&mut self, timeout: Duration) -> Result<HandFeedback, DriverError> {
        if let Err(e) = self.read_feedback(Instant::now() + timeout) {
            let e = self.error(e);
            return Err(self.fail(e));
        }
        self.update_servo_angles();
        let mut out = HandFeedback::default();
        self.kinematics
            .servos_to_tendons(&self.servo_rad, &mut self.tendon_mm);
        out.q_rad = self.kinematics.tendons_to_joints(&self.tendon_mm);
        let rad_s = self.model.units.rad_s_per_velocity_unit();
        for (w, &v) in self.servo_rad.iter_mut().zip(&self.present_velocity) {
            *w = f64::from(v) * rad_s;
        }
        self.kinematics
            .servos_to_tendons(&self.servo_rad, &mut self.tendon_mm);
        out.dq_rad_s = self.kinematics.tendons_to_joints(&self.tendon_mm);
        Ok(out)
    }

    /// Sends the goal positions for joint angles `q_rad`: tendon lengths, servo angles, the
    /// slack offset, counts from each servo's zero; a goal outside a servo's position limits is
    /// clamped to them and counted. A bus error turns the torque off.
    pub fn command(&mut self, q_rad: &[f64; HAND_ACTUATED]) -> Result<(), DriverError> {
        if !self.torque_on {
            return Err(DriverError::TorqueOff);
        }
        self.kinematics
            .joints_to_tendons(q_rad, &mut self.tendon_mm);
        self.kinematics
            .tendons_to_servos(&self.tendon_mm, &mut self.servo_rad);
        let rad_per_count = self.model.units.rad_per_count();
        for (k, s) in self.model.servos.iter().enumerate() {
            let goal = self.servo_rad[k] + self.slack.offset_for_goal(k, self.servo_rad[k]);
            let count = f64::from(s.zero_count) + (goal / rad_per_count).round();
            let clamped = count.clamp(f64::from(s.min_count), f64::from(s.max_count));
            if clamped != count {
                self.position_clamps[k] += 1;
            }
            self.goal_count[k] = clamped as i32;
        }
        let goal_count = &self.goal_count;
        if let Err(e) = self
            .bus
            .sync_write(&self.ids, GOAL_POSITION, |k| goal_count[k].to_le_bytes())
        {
            let e = self.error(e);
            return Err(self.fail(e));
        }
        Ok(())
    }

    /// Turns every servo's torque off; the driver commands nothing after this.
    pub fn shutdown(&mut self) -> Result<(), DriverError> {
        self.torque_off().map_err(|e| self.error(e))
    }

    pub fn model(&self) -> &HandModel {
        &self.model
    }

    pub fn kinematics(&self) -> &TendonKinematics {
        &self.kinematics
    }

    pub fn torque_on(&self) -> bool {
        self.torque_on
    }

    /// Goals clamped to servo `k`'s position limits since start.
    pub fn position_clamps(&self, k: usize) -> u64 {
        self.position_clamps[k]
    }

    /// Goals clamped to any servo's position limits since start.
    pub fn total_position_clamps(&self) -> u64 {
        self.position_clamps.iter().sum()
    }

    /// Goal current of servo `k` (units of the servo), and whether its current limit cut it.
    pub fn goal_current(&self, k: usize) -> (u16, bool) {
        (self.goal_current[k], self.current_clamped[k])
    }

    /// The last goal positions sent (counts).
    pub fn goal_counts(&self) -> &[i32] {
        &self.goal_count
    }

    /// The last present currents read (units of the servo).
    pub fn present_currents(&self) -> &[i16] {
        &self.present_current
    }

    /// Cycles that started more than a period late.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    fn read_feedback(&mut self, deadline: Instant) -> Result<(), BusError> {
        let (count, velocity, current) = (
            &mut self.present_count,
            &mut self.present_velocity,
            &mut self.present_current,
        );
        self.bus
            .sync_read(&self.ids, FEEDBACK_START, FEEDBACK_LEN, deadline, |k, b| {
                let (c, v, p) = control_table::decode_feedback(b);
                current[k] = c;
                velocity[k] = v;
                count[k] = p;
            })
    }

    /// Servo angles from the zero, less the slack offset: what the joints see.
    fn update_servo_angles(&mut self) {
        let rad_per_count = self.model.units.rad_per_count();
        for (k, s) in self.model.servos.iter().enumerate() {
            let from_zero = f64::from(self.present_count[k] - s.zero_count) * rad_per_count;
            self.servo_rad[k] = from_zero - self.slack.offset(k);
        }
    }

    fn torque_off(&mut self) -> Result<(), BusError> {
        self.torque_on = false;
        self.bus.sync_write(&self.ids, TORQUE_ENABLE, |_| [0])
    }

    /// Best effort: the torque off after a bus error (a silent servo does not stop the others).
    fn fail(&mut self, e: DriverError) -> DriverError {
        let _ = self.torque_off();
        e
    }

    fn error(&self, e: BusError) -> DriverError {
        match e {
            BusError::Servo { id, fault } => {
                let k = self.ids.iter().position(|&i| i == id);
                DriverError::Servo {
                    id,
                    fault,
                    role: k
                        .map_or_else(|| "not in the hand file".into(), |k| self.roles[k].clone()),
                }
            }
            source => DriverError::Bus {
                port: self.port.clone(),
                source,
            },
        }
    }

    fn servo_error(&self, k: usize, fault: ServoFault) -> DriverError {
        DriverError::Servo {
            id: self.ids[k],
            fault,
            role: self.roles[k].clone(),
        }
    }
}

impl Drop for TendonHand {
    fn drop(&mut self) {
        // Every path out (shutdown, an error, a panic unwinding) leaves the hand limp, not
        // holding a grasp no one controls. Sent even if torque_on is false: it costs one packet.
        let _ = self.torque_off();
    }
}
