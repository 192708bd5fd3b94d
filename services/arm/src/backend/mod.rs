//! The arm's backends (ros2_control style: the controller never talks to a device, only to a
//! backend). The hardware paces the loop: `next_state` returns the robot's 1 kHz state as an
//! [`ArmHardwareState`](station_msgs::ArmHardwareState), the controller answers it with seven
//! joint torques. The simulated arm is the shared [`SimArm`] of `station-service`; the real one is
//! a Franka Panda over FCI ([`FrankaBackend`]).

mod franka;
mod franka_news;

pub use franka::{FrankaBackend, FrankaSession, FrankaSettings};
pub use station_service::hardware::{Backend, BackendError, SimArm};
