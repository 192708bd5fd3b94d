//! policy-bench: the candle policy against the PyTorch reference, same weights, inputs, noise and
//! thread count, in one run (see the crate's README).

use std::process::ExitCode;

use clap::Parser;
use policy_bench::bench::{self, Options};

fn main() -> ExitCode {
    let opts = Options::parse();
    // candle sizes its thread pools from these on first use; nothing has run yet.
    // SAFETY: single-threaded here, before any pool or other thread exists.
    unsafe {
        std::env::set_var("RAYON_NUM_THREADS", opts.threads.to_string());
        std::env::set_var("CANDLE_NUM_THREADS", opts.threads.to_string());
    }
    match bench::run(&opts) {
        Ok(report) => {
            print!("{}", report.markdown());
            eprintln!(
                "policy-bench: wrote policy.json and policy.md to {}",
                opts.out.display()
            );
            let disagree: Vec<&str> = report
                .configs
                .iter()
                .filter(|c| c.check.as_ref().is_some_and(|k| !k.agree))
                .map(|c| c.name.as_str())
                .collect();
            if disagree.is_empty() {
                ExitCode::SUCCESS
            } else {
                // The timings then compare different computations.
                eprintln!(
                    "policy-bench: candle and torch disagree on {}",
                    disagree.join(", ")
                );
                ExitCode::FAILURE
            }
        }
        Err(e) => {
            eprintln!("policy-bench: {e:#}");
            ExitCode::FAILURE
        }
    }
}
