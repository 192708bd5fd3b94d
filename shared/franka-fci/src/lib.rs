//! Franka Control Interface (FCI) for a Panda / FER arm, protocol version 5 — the version of
//! libfranka 0.9.0-0.9.2 (research_interface in libfranka-common e6aa0fc).
//!
//! - [`wire`]: the TCP command messages (port 1337) and the UDP `RobotState` / `RobotCommand`,
//!   encoded field by field, little endian, packed, with length checks.
//! - [`FciClient`]: connect, version check, start torque control, 1 kHz state/torque exchange.
//! - [`fake_server`]: a fake robot on loopback for tests in this and other crates.
//!
//! The commands the client sends, each answered by the fake as the robot would: Connect, Move
//! (torque control: external controller over a zero joint-velocity generator), StopMove,
//! SetCollisionBehavior, SetLoad and AutomaticErrorRecovery; over UDP, RobotCommand with the
//! torques. Move and AutomaticErrorRecovery can be sent without waiting
//! ([`FciClient::request_torque_control`], [`FciClient::request_error_recovery`]) so a loop keeps
//! reading states meanwhile. The other commands of protocol v5 (GetCartesianLimit, the robot's
//! own impedance setters, SetGuidingMode, SetEEToK, SetNEToEE, SetFilters, LoadModelLibrary) are
//! not sent; the fake refuses them as violations.
//!
//! Per tick a controller calls [`FciClient::receive_state`], computes torques from it, and
//! answers with [`FciClient::send_torques`] echoing that state's `message_id`.

pub mod client;
pub mod fake_server;
mod net;
pub mod wire;

pub use client::{ClientConfig, FciClient, FciError};
pub use net::CommandChannelError;
pub use wire::{PROTOCOL_VERSION, RobotCommand, RobotState, WireError};
