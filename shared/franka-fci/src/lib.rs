//! Franka Control Interface (FCI) for a Panda / FER arm, protocol version 5 — the version of
//! libfranka 0.9.0-0.9.2 (research_interface in libfranka-common e6aa0fc).
//!
//! - [`wire`]: the TCP command messages (port 1337) and the UDP `RobotState` / `RobotCommand`,
//!   encoded field by field, little endian, packed, with length checks.
//! - [`FciClient`]: connect, version check, start torque control, 1 kHz state/torque exchange.
//! - [`fake_server`]: a fake robot on loopback for tests in this and other crates.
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
