//! The policy server (docs/architecture.md sections 1, 7 and 8): reads the three cameras' frames in
//! place and the arm and hand states, keeps the observation horizon (Ho = 2 at the policy rate),
//! reuses the image embeddings of earlier steps, and answers each `policy/request` with a 48 x 25
//! chunk.

#[cfg(test)]
mod fake_model;
pub mod history;
pub mod model;
pub mod serve;
pub mod server;

pub use model::{CandlePolicy, ChunkModel, ModelSpec};
pub use serve::{LoopSettings, PolicyLoop, PolicyPorts};
pub use server::{PolicyServer, ServeError, ServerCounters, ServerSettings};
