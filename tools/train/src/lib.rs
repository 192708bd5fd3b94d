//! The trainer of the station's diffusion policy (the mimic-one recipe: AdamW lr 3e-4, weight
//! decay 1e-6, cosine decay after 2000 warm-up steps, an EMA of the weights as Diffusion Policy
//! keeps one, 120 epochs), on the policy server's own model code (`policy-model`).

pub mod adamw;
pub mod config;
pub mod data;
pub mod ema;
pub mod schedule;
pub mod synthetic;
pub mod trainer;
