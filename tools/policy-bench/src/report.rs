//! The run's results: JSON (everything, raw samples included) and a Markdown table per config.

use std::collections::BTreeMap;
use std::fmt::Write;

use serde::Serialize;

use crate::stats::{Agreement, Summary};
use crate::torch_side::TorchReport;
use crate::{CASES, CHUNK_BUDGET_MS};

#[derive(Clone, Debug, Serialize)]
pub struct Side {
    pub load_s: f64,
    /// 1-minute load average of the machine as this side started.
    pub load_average: Option<f64>,
    pub summary: BTreeMap<String, Summary>,
    pub samples_ns: BTreeMap<String, Vec<u64>>,
}

impl Side {
    pub fn new(
        load_s: f64,
        samples_ns: BTreeMap<String, Vec<u64>>,
        load_average: Option<f64>,
    ) -> Self {
        let summary = samples_ns
            .iter()
            .filter_map(|(k, v)| Summary::of(v).map(|s| (k.clone(), s)))
            .collect();
        Self {
            load_s,
            load_average,
            summary,
            samples_ns,
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct Parameters {
    pub vision: usize,
    pub unet: usize,
    pub total: usize,
}

/// Both sides on the same inputs: embeddings of every frame, the first UNet output, the chunk.
#[derive(Clone, Debug, Serialize)]
pub struct Check {
    pub embeddings: Agreement,
    pub eps: Agreement,
    pub actions: Agreement,
    /// Largest allowed `max |diff| / max(1, max |ref|)` for this dtype.
    pub tolerance: f64,
    pub agree: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct ConfigResult {
    pub name: String,
    pub checkpoint: String,
    pub parameters: Parameters,
    pub denoising_steps: usize,
    pub candle: Side,
    pub torch: Option<Side>,
    /// Versions and settings the PyTorch side reported (timings are in `torch`).
    pub torch_info: Option<TorchReport>,
    /// Why there is no PyTorch side.
    pub torch_unavailable: Option<String>,
    pub check: Option<Check>,
}

#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// Where both sides ran: "cpu" or "cuda".
    pub device: String,
    pub threads: usize,
    pub candle_dtype: String,
    pub torch_dtype: String,
    pub warmup: usize,
    pub reps: usize,
    pub chunk_budget_ms: f64,
    /// OMP_WAIT_POLICY given to the PyTorch side (None: its default).
    pub omp_wait_policy: Option<String>,
    pub cpus: usize,
    /// CPU model, vector extensions, load: figures of different machines do not compare.
    pub machine: bench_machine::Machine,
    pub configs: Vec<ConfigResult>,
}

fn ms(v: f64) -> String {
    if v < 10.0 {
        format!("{v:.2}")
    } else if v < 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

fn millions(n: usize) -> String {
    format!("{:.1} M", n as f64 / 1e6)
}

fn label(key: &str, steps: usize) -> String {
    let l = CASES
        .iter()
        .find(|(k, _)| *k == key)
        .map_or(key, |(_, l)| *l);
    l.replace("DDIM sample", &format!("{steps}-step DDIM sample"))
}

impl BenchReport {
    pub fn markdown(&self) -> String {
        let mut s = format!("{}\n\n", self.machine);
        // CPU runs read as before; a GPU run names its device (torch's name of the GPU if known).
        let on_device = if self.device == "cpu" {
            String::new()
        } else {
            let gpu = self
                .configs
                .iter()
                .find_map(|c| c.torch_info.as_ref().and_then(|t| t.device.clone()));
            format!(" on {}", gpu.unwrap_or_else(|| self.device.clone()))
        };
        for c in &self.configs {
            let _ = writeln!(
                s,
                "### {} (vision {}, UNet {} parameters): candle {} vs PyTorch {}{}, {} threads each, batch 1, {} reps after {} warm-up\n",
                c.name,
                millions(c.parameters.vision),
                millions(c.parameters.unet),
                self.candle_dtype,
                self.torch_dtype,
                on_device,
                self.threads,
                self.reps,
                self.warmup
            );
            s.push_str("| stage | candle p50 | p90 | max | torch p50 | p90 | max | candle / torch (p50) |\n");
            s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|\n");
            for (key, _) in CASES {
                let Some(ours) = c.candle.summary.get(key) else {
                    continue;
                };
                let theirs = c.torch.as_ref().and_then(|t| t.summary.get(key));
                let (t50, t90, tmax, ratio) = match theirs {
                    Some(t) => (
                        ms(t.p50_ms),
                        ms(t.p90_ms),
                        ms(t.max_ms),
                        format!("{:.2}x", ours.p50_ms / t.p50_ms),
                    ),
                    None => ("-".into(), "-".into(), "-".into(), "-".into()),
                };
                let _ = writeln!(
                    s,
                    "| {} | {} | {} | {} | {t50} | {t90} | {tmax} | {ratio} |",
                    label(key, c.denoising_steps),
                    ms(ours.p50_ms),
                    ms(ours.p90_ms),
                    ms(ours.max_ms)
                );
            }
            s.push_str("\nTimes in ms.");
            let la = |x: Option<&Side>| x.and_then(|x| x.load_average).map(|l| format!("{l:.1}"));
            match (la(Some(&c.candle)), la(c.torch.as_ref())) {
                (Some(a), Some(b)) => {
                    let _ = write!(
                        s,
                        " Load average as each side started ({} CPUs): candle {a}, torch {b}.",
                        self.cpus
                    );
                }
                (Some(a), None) => {
                    let _ = write!(
                        s,
                        " Load average as the candle side started ({} CPUs): {a}.",
                        self.cpus
                    );
                }
                _ => {}
            }
            if c.torch.is_some() {
                let _ = write!(
                    s,
                    " OMP_WAIT_POLICY of the PyTorch side: {}.",
                    self.omp_wait_policy
                        .as_deref()
                        .unwrap_or("unset (torch's default)")
                );
            }
            if c.torch.is_some() {
                s.push_str(
                    " The PyTorch UNet (tools/reference) computes its FiLM conditioning inside every \
                     forward; it has no separate prepare.",
                );
            }
            s.push('\n');
            if let Some(why) = &c.torch_unavailable {
                let _ = writeln!(s, "\nNo PyTorch side: {why}.");
            }
            if let Some(k) = &c.check {
                let a = |x: &Agreement| {
                    format!("{:.1e} (max |torch| {:.2})", x.max_abs_diff, x.max_abs_ref)
                };
                let _ = writeln!(
                    s,
                    "\nSame inputs and noise, max |candle - torch|: embeddings {}, first UNet output {}, \
                     chunk {}: {} (tolerance {:.0e} relative).",
                    a(&k.embeddings),
                    a(&k.eps),
                    a(&k.actions),
                    if k.agree { "agree" } else { "DISAGREE" },
                    k.tolerance
                );
            }
            let budget = |side: &str, sm: Option<&Summary>| {
                sm.map(|x| {
                    format!(
                        "{side} p50 {} / max {} ms ({:.0} % / {:.0} %)",
                        ms(x.p50_ms),
                        ms(x.max_ms),
                        100.0 * x.p50_ms / CHUNK_BUDGET_MS,
                        100.0 * x.max_ms / CHUNK_BUDGET_MS
                    )
                })
            };
            for (key, what) in [
                ("sample", format!("{}-step sample", c.denoising_steps)),
                ("chunk", "whole chunk".into()),
            ] {
                let parts: Vec<String> = [
                    budget("candle", c.candle.summary.get(key)),
                    budget("torch", c.torch.as_ref().and_then(|t| t.summary.get(key))),
                ]
                .into_iter()
                .flatten()
                .collect();
                let _ = writeln!(
                    s,
                    "\nAgainst the {:.0} ms chunk budget, {what}: {}.",
                    CHUNK_BUDGET_MS,
                    parts.join("; ")
                );
            }
            s.push('\n');
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn side(scale: u64) -> Side {
        let samples = CASES
            .iter()
            .map(|(k, _)| (k.to_string(), vec![10_000_000 * scale, 20_000_000 * scale]))
            .collect();
        Side::new(0.1, samples, Some(0.5))
    }

    #[test]
    fn table_has_every_case_and_the_ratio() {
        let mut torch = side(2);
        torch.summary.remove("prepare");
        let r = BenchReport {
            device: "cpu".into(),
            threads: 2,
            candle_dtype: "f32".into(),
            torch_dtype: "f32".into(),
            warmup: 1,
            reps: 2,
            chunk_budget_ms: CHUNK_BUDGET_MS,
            omp_wait_policy: None,
            cpus: 2,
            machine: bench_machine::Machine::now(),
            configs: vec![ConfigResult {
                name: "tiny".into(),
                checkpoint: "x".into(),
                parameters: Parameters {
                    vision: 1,
                    unet: 2,
                    total: 3,
                },
                denoising_steps: 16,
                candle: side(1),
                torch: Some(torch),
                torch_info: None,
                torch_unavailable: None,
                check: None,
            }],
        };
        let md = r.markdown();
        let rows: Vec<&str> = md
            .lines()
            .filter(|l| l.starts_with("| ") && !l.starts_with("| stage"))
            .collect();
        assert_eq!(rows.len(), CASES.len(), "{md}");
        // candle p50 10 ms against torch 20 ms.
        assert!(
            rows.iter()
                .find(|l| l.contains("16-step DDIM sample"))
                .unwrap()
                .ends_with("| 0.50x |"),
            "{md}"
        );
        // A case the PyTorch side does not time shows dashes, not a ratio.
        assert!(
            rows.iter()
                .find(|l| l.contains("prepare"))
                .unwrap()
                .ends_with("| - |"),
            "{md}"
        );
        assert!(
            md.contains(
                "667 ms chunk budget, 16-step sample: candle p50 10.0 / max 20.0 ms (2 % / 3 %)"
            ),
            "{md}"
        );
    }
}
