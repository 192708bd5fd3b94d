//! The hand file: the hand described as muscle groups, as the Faive hand's `hand_defs.yaml` does
//! (`joint_ids`, `tendon_ids`, `motor_ids`, `motor_map`, `spool_rad`), in TOML, with the tendon
//! geometry and the per-servo calibration and limits beside them. [`HandModel::load`] reads and
//! checks it; every error names the file and the field.
//!
//! A muscle group is a set of joints and the tendons and servos that move only them. Per tendon
//! (in `tendon_ids` order): the servo that winds it (`motor_map`; an antagonistic pair shares
//! one), the signed spool radius (`spool_rad_mm`: the sign is the wind direction, positive when
//! turning the servo forward lengthens the tendon), the moment arm about each of the group's
//! joints (`moment_arms_mm`, one row per tendon in `joint_ids` order, signed: positive when the
//! tendon lengthens as the joint angle grows) and the slack it takes up before it pulls
//! (`slack_mm`). Per servo (in `motor_ids` order): its calibrated zero (`zero_count`, the servo's
//! position with every joint of the group at 0), its position limits around that zero
//! (`position_limits_count`) and its current limit (`current_limit_ma`).

use serde::Deserialize;
use station_msgs::{HAND_ACTUATED, HAND_ACTUATED_NAMES};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The Dynamixel position range in current-based position mode (256 turns each way).
pub const POSITION_RANGE_COUNT: i64 = 1_048_575;

/// The largest id a servo may have (253..255 are reserved; 254 is the broadcast id).
pub const MAX_SERVO_ID: i64 = 252;

#[derive(Debug, thiserror::Error)]
pub enum HandFileError {
    #[error("{file}: {source}")]
    Read {
        file: PathBuf,
        source: std::io::Error,
    },
    /// A TOML syntax or type error; the message names the line and column.
    #[error("{file}: {message}")]
    Parse { file: PathBuf, message: String },
    #[error("{file}: {field}: {message}")]
    Invalid {
        file: PathBuf,
        field: String,
        message: String,
    },
}

/// The servo model's units (one model for the whole hand: XM430/XH430 series).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoUnits {
    /// For people and logs only.
    pub model: String,
    pub counts_per_rev: u32,
    /// One unit of Goal Current / Present Current.
    pub current_unit_ma: f64,
    /// One unit of Present Velocity.
    pub velocity_unit_rpm: f64,
    /// Output torque per ampere at the servo's horn (gearbox included).
    pub torque_constant_nm_per_a: f64,
}

impl ServoUnits {
    pub fn rad_per_count(&self) -> f64 {
        std::f64::consts::TAU / f64::from(self.counts_per_rev)
    }

    pub fn rad_s_per_velocity_unit(&self) -> f64 {
        self.velocity_unit_rpm * std::f64::consts::TAU / 60.0
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHandFile {
    servo: ServoUnits,
    muscle_groups: BTreeMap<String, RawMuscleGroup>,
}

// Integers as i64 so that a negative or oversized id gets our message, naming the field.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMuscleGroup {
    joint_ids: Vec<i64>,
    tendon_ids: Vec<i64>,
    motor_ids: Vec<i64>,
    motor_map: Vec<i64>,
    spool_rad_mm: Vec<f64>,
    moment_arms_mm: Vec<Vec<f64>>,
    slack_mm: Vec<f64>,
    zero_count: Vec<i64>,
    position_limits_count: Vec<[i64; 2]>,
    current_limit_ma: Vec<f64>,
}

/// One servo, as the driver commands it.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoSpec {
    pub id: u8,
    pub group: String,
    /// The actuated joints of its muscle group (indices in `HAND_ACTUATED_NAMES` order).
    pub joints: Vec<usize>,
    /// The tendons it winds (indices into [`HandModel::tendons`]).
    pub tendons: Vec<usize>,
    /// Its position with the group's joints at 0.
    pub zero_count: i32,
    /// Absolute position limits (zero plus the file's limits around it).
    pub min_count: i32,
    pub max_count: i32,
    pub current_limit_ma: f64,
}

/// One tendon.
#[derive(Debug, Clone, PartialEq)]
pub struct TendonSpec {
    /// Its id in the file.
    pub id: usize,
    /// The servo that winds it (index into [`HandModel::servos`]).
    pub servo: usize,
    /// Signed: the sign is the wind direction.
    pub spool_rad_mm: f64,
    /// Length change per radian of each actuated joint (0 for the joints it does not cross).
    pub moment_arms_mm: [f64; HAND_ACTUATED],
    pub slack_mm: f64,
}

/// A checked hand file.
#[derive(Debug, Clone, PartialEq)]
pub struct HandModel {
    pub file: PathBuf,
    pub units: ServoUnits,
    /// Groups in name order, each group's servos in `motor_ids` order.
    pub servos: Vec<ServoSpec>,
    /// Groups in name order, each group's tendons in `tendon_ids` order.
    pub tendons: Vec<TendonSpec>,
}

impl HandModel {
    pub fn load(path: &Path) -> Result<Self, HandFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| HandFileError::Read {
            file: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Checks `text` as if it were the contents of `path` (which names the errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, HandFileError> {
        let raw: RawHandFile = toml::from_str(text).map_err(|e| HandFileError::Parse {
            file: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Checker { file: path }.model(raw)
    }

    /// Where a servo sits, for errors: `muscle group index: joints index_abd, index_mcp;
    /// tendons 8, 9` (the joints its tendons cross).
    pub fn servo_role(&self, servo: usize) -> String {
        let s = &self.servos[servo];
        let joints: Vec<&str> = s
            .joints
            .iter()
            .filter(|&&j| {
                s.tendons
                    .iter()
                    .any(|&t| self.tendons[t].moment_arms_mm[j] != 0.0)
            })
            .map(|&j| HAND_ACTUATED_NAMES[j])
            .collect();
        let tendons: Vec<String> = s
            .tendons
            .iter()
            .map(|&t| self.tendons[t].id.to_string())
            .collect();
        format!(
            "muscle group {}: joints {}; tendons {}",
            s.group,
            joints.join(", "),
            tendons.join(", ")
        )
    }
}

struct Checker<'a> {
    file: &'a Path,
}

impl Checker<'_> {
    fn err(&self, field: impl Into<String>, message: impl Into<String>) -> HandFileError {
        HandFileError::Invalid {
            file: self.file.to_path_buf(),
            field: field.into(),
            message: message.into(),
        }
    }

    fn model(&self, raw: RawHandFile) -> Result<HandModel, HandFileError> {
        let units = self.units(raw.servo)?;
        if raw.muscle_groups.is_empty() {
            return Err(self.err("muscle_groups", "no muscle group"));
        }
        let mut joint_group: [Option<&str>; HAND_ACTUATED] = [None; HAND_ACTUATED];
        let mut tendon_group: BTreeMap<i64, &str> = BTreeMap::new();
        let mut servo_group: BTreeMap<i64, &str> = BTreeMap::new();
        let mut servos = Vec::new();
        let mut tendons = Vec::new();
        for (name, g) in &raw.muscle_groups {
            let f = |k: &str| format!("muscle_groups.{name}.{k}");
            let same_len = |k: &str, len: usize, of: &str, want: usize| {
                if len == want {
                    Ok(())
                } else {
                    Err(self.err(f(k), format!("has {len} entries, {of} has {want}")))
                }
            };
            if g.joint_ids.is_empty() {
                return Err(self.err(f("joint_ids"), "no joint"));
            }
            let mut joints = Vec::with_capacity(g.joint_ids.len());
            for (k, &j) in g.joint_ids.iter().enumerate() {
                if !(0..HAND_ACTUATED as i64).contains(&j) {
                    return Err(self.err(
                        format!("{}[{k}]", f("joint_ids")),
                        format!(
                            "joint {j}: the hand's actuated joints are 0..{} (station_msgs::HAND_ACTUATED_NAMES order)",
                            HAND_ACTUATED - 1
                        ),
                    ));
                }
                let j = j as usize;
                if let Some(other) = joint_group[j].replace(name) {
                    return Err(self.err(
                        format!("{}[{k}]", f("joint_ids")),
                        format!(
                            "joint {j} ({}) is already in muscle group {other}",
                            HAND_ACTUATED_NAMES[j]
                        ),
                    ));
                }
                joints.push(j);
            }
            let n_t = g.tendon_ids.len();
            if n_t == 0 {
                return Err(self.err(f("tendon_ids"), "no tendon"));
            }
            same_len("motor_map", g.motor_map.len(), "tendon_ids", n_t)?;
            same_len("spool_rad_mm", g.spool_rad_mm.len(), "tendon_ids", n_t)?;
            same_len("moment_arms_mm", g.moment_arms_mm.len(), "tendon_ids", n_t)?;
            same_len("slack_mm", g.slack_mm.len(), "tendon_ids", n_t)?;
            let n_m = g.motor_ids.len();
            if n_m == 0 {
                return Err(self.err(f("motor_ids"), "no motor"));
            }
            same_len("zero_count", g.zero_count.len(), "motor_ids", n_m)?;
            same_len(
                "position_limits_count",
                g.position_limits_count.len(),
                "motor_ids",
                n_m,
            )?;
            same_len(
                "current_limit_ma",
                g.current_limit_ma.len(),
                "motor_ids",
                n_m,
            )?;

            let first_servo = servos.len();
            for (k, &id) in g.motor_ids.iter().enumerate() {
                let at = |key: &str| format!("{}[{k}]", f(key));
                if !(1..=MAX_SERVO_ID).contains(&id) {
                    return Err(self.err(
                        at("motor_ids"),
                        format!("servo id {id}: must be between 1 and {MAX_SERVO_ID}"),
                    ));
                }
                if let Some(other) = servo_group.insert(id, name) {
                    return Err(self.err(
                        at("motor_ids"),
                        format!("servo id {id} is already in muscle group {other}"),
                    ));
                }
                let zero = g.zero_count[k];
                if zero.abs() > POSITION_RANGE_COUNT {
                    return Err(self.err(
                        at("zero_count"),
                        format!("{zero} is outside the servo's range +-{POSITION_RANGE_COUNT}"),
                    ));
                }
                let [lo, hi] = g.position_limits_count[k];
                if !(lo < 0 && hi > 0) {
                    return Err(self.err(
                        at("position_limits_count"),
                        format!("[{lo}, {hi}] must hold the zero: [negative, positive] around zero_count"),
                    ));
                }
                if (zero + lo).abs() > POSITION_RANGE_COUNT
                    || (zero + hi).abs() > POSITION_RANGE_COUNT
                {
                    return Err(self.err(
                        at("position_limits_count"),
                        format!(
                            "zero_count {zero} + [{lo}, {hi}] leaves the servo's range +-{POSITION_RANGE_COUNT}"
                        ),
                    ));
                }
                let current = g.current_limit_ma[k];
                if !(current.is_finite() && current > 0.0) {
                    return Err(self.err(
                        at("current_limit_ma"),
                        format!("must be > 0, got {current}"),
                    ));
                }
                servos.push(ServoSpec {
                    id: id as u8,
                    group: name.clone(),
                    joints: joints.clone(),
                    tendons: Vec::new(),
                    zero_count: zero as i32,
                    min_count: (zero + lo) as i32,
                    max_count: (zero + hi) as i32,
                    current_limit_ma: current,
                });
            }

            for (k, &t) in g.tendon_ids.iter().enumerate() {
                let at = |key: &str| format!("{}[{k}]", f(key));
                if t < 0 {
                    return Err(self.err(at("tendon_ids"), format!("tendon id {t}: must be >= 0")));
                }
                if let Some(other) = tendon_group.insert(t, name) {
                    return Err(self.err(
                        at("tendon_ids"),
                        format!("tendon id {t} is already in muscle group {other}"),
                    ));
                }
                let motor = g.motor_map[k];
                let Some(m) = g.motor_ids.iter().position(|&id| id == motor) else {
                    return Err(self.err(
                        at("motor_map"),
                        format!(
                            "servo {motor} is not in this group's motor_ids {:?}",
                            g.motor_ids
                        ),
                    ));
                };
                let spool = g.spool_rad_mm[k];
                if !(spool.is_finite() && spool != 0.0) {
                    return Err(self.err(
                        at("spool_rad_mm"),
                        format!(
                            "must be finite and not 0 (its sign is the wind direction), got {spool}"
                        ),
                    ));
                }
                let row = &g.moment_arms_mm[k];
                if row.len() != joints.len() {
                    return Err(self.err(
                        at("moment_arms_mm"),
                        format!("has {} entries, joint_ids has {}", row.len(), joints.len()),
                    ));
                }
                let mut moment_arms_mm = [0.0; HAND_ACTUATED];
                for (c, &r) in row.iter().enumerate() {
                    if !r.is_finite() {
                        return Err(self.err(at("moment_arms_mm"), format!("entry {c} is {r}")));
                    }
                    moment_arms_mm[joints[c]] = r;
                }
                let slack = g.slack_mm[k];
                if !(slack.is_finite() && slack >= 0.0) {
                    return Err(self.err(at("slack_mm"), format!("must be >= 0, got {slack}")));
                }
                servos[first_servo + m].tendons.push(tendons.len());
                tendons.push(TendonSpec {
                    id: t as usize,
                    servo: first_servo + m,
                    spool_rad_mm: spool,
                    moment_arms_mm,
                    slack_mm: slack,
                });
            }
            for (k, s) in servos[first_servo..].iter().enumerate() {
                if s.tendons.is_empty() {
                    return Err(self.err(
                        format!("{}[{k}]", f("motor_ids")),
                        format!(
                            "servo {} winds no tendon (it is in no motor_map entry)",
                            s.id
                        ),
                    ));
                }
            }
        }
        if let Some(j) = joint_group.iter().position(Option::is_none) {
            return Err(self.err(
                "muscle_groups",
                format!(
                    "joint {j} ({}) is in no muscle group",
                    HAND_ACTUATED_NAMES[j]
                ),
            ));
        }
        Ok(HandModel {
            file: self.file.to_path_buf(),
            units,
            servos,
            tendons,
        })
    }

    fn units(&self, u: ServoUnits) -> Result<ServoUnits, HandFileError> {
        let positive = |v: f64, k: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(self.err(format!("servo.{k}"), format!("must be > 0, got {v}")))
            }
        };
        if u.counts_per_rev == 0 {
            return Err(self.err("servo.counts_per_rev", "must be > 0"));
        }
        positive(u.current_unit_ma, "current_unit_ma")?;
        positive(u.velocity_unit_rpm, "velocity_unit_rpm")?;
        positive(u.torque_constant_nm_per_a, "torque_constant_nm_per_a")?;
        Ok(u)
    }
}
