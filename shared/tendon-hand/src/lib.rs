//! The real tendon-driven hand: 16 actuated joints moved by antagonistic tendons that Dynamixel
//! servos wind on one RS-485 bus (Protocol 2.0), as the Faive hand (the mimic hand's
//! predecessor) drives them.
//!
//! - [`hand_file`]: the hand file (muscle groups: joints, tendons, servos, spools, moment arms,
//!   slack, calibration and limits), checked with errors that name the field.
//! - [`kinematics`]: joint angles to tendon lengths to servo angles and back (least squares).
//! - [`slack`]: the pretension offset toward the tendon that pulls.
//! - [`bus`]: the bus through the `dynamixel2` crate, errors naming the servo.
//! - [`driver`]: [`TendonHand`]: start-up, the cycle (feedback read, goal write), limits,
//!   torque off on shutdown, drop and error.
//! - [`fake`]: a fake servo bus on a pseudo-terminal for tests.

pub mod bus;
pub mod control_table;
pub mod driver;
pub mod fake;
pub mod hand_file;
pub mod kinematics;
pub mod slack;

pub use bus::{BusError, ServoFault};
pub use driver::{BusConfig, DriverError, HandFeedback, TendonHand};
pub use hand_file::{HandFileError, HandModel};
pub use kinematics::TendonKinematics;
