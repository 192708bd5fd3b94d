//! policy-bench: inference time of the candle policy (`policy-model`) against the PyTorch
//! reference of `tools/reference` on the same weights, inputs, noise and thread count, in one run,
//! with a check that both compute the same chunk.

pub mod bench;
pub mod candle_side;
pub mod inputs;
pub mod report;
pub mod stats;
pub mod torch_side;

/// The timed pieces, in the order both sides run them: (key, what it is).
pub const CASES: [(&str, &str); 6] = [
    ("encode3", "encode 3 images (newest frame of each camera)"),
    ("encode1", "encode 1 image"),
    (
        "prepare",
        "UNet prepare (global half of every FiLM projection)",
    ),
    (
        "step",
        "1 denoising step (UNet forward, conditioning prepared)",
    ),
    (
        "sample",
        "DDIM sample (conditioning + all steps + de-normalise)",
    ),
    ("chunk", "chunk as the server runs it (encode 3 + sample)"),
];

/// Inference budget of one chunk, docs/architecture.md section 7: a new chunk is requested after
/// the 10th of 48 actions; 10 actions at 15 Hz = 667 ms.
pub const CHUNK_BUDGET_MS: f64 = 10.0 / 15.0 * 1000.0;
