//! The trainer of the station's diffusion policy (the mimic-one recipe: AdamW lr 3e-4, weight
//! decay 1e-6, cosine decay after 2000 warm-up steps, an EMA of the weights as Diffusion Policy
//! keeps one, 120 epochs).

pub mod ema;
pub mod schedule;
