//! The PyTorch side: `torch_side.py` as a subprocess; it writes its timings as JSON and what it
//! computed as safetensors.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail};
use candle_core::{DType, Device};
use serde::{Deserialize, Serialize};

/// Exit status of `torch_side.py` when torch (or transformers/diffusers/safetensors) is missing.
const EXIT_UNAVAILABLE: i32 = 3;

#[derive(Clone, Debug, Deserialize, Serialize)]
pub struct TorchReport {
    pub ok: bool,
    pub python: Option<String>,
    pub error: Option<String>,
    pub torch: Option<String>,
    pub threads: Option<usize>,
    /// Where it ran ("cpu", or "cuda" with the GPU's name).
    #[serde(default)]
    pub device: Option<String>,
    pub mkl: Option<bool>,
    pub mkldnn: Option<bool>,
    /// transformers' attention implementation of the vision tower (e.g. "sdpa").
    pub attention: Option<String>,
    pub load_s: Option<f64>,
    #[serde(default)]
    pub timings_ns: BTreeMap<String, Vec<u64>>,
}

pub struct TorchRun {
    pub report: TorchReport,
    pub embeddings: Vec<f32>,
    pub eps: Vec<f32>,
    pub actions: Vec<f32>,
}

/// How to start the script.
#[derive(Clone, Debug)]
pub struct TorchSide {
    pub python: PathBuf,
    pub script: PathBuf,
    pub threads: usize,
    pub omp_wait_policy: Option<String>,
    /// "cpu" or "cuda" (torch's device name).
    pub device: String,
}

/// Torch is missing or the interpreter cannot run at all: a plain sentence for the report.
#[derive(Debug)]
pub struct Unavailable(pub String);

impl TorchSide {
    fn command(&self) -> Command {
        let mut c = Command::new(&self.python);
        c.arg(&self.script)
            .arg("--threads")
            .arg(self.threads.to_string())
            .arg("--device")
            .arg(&self.device);
        // Both OpenMP (torch's intra-op pool) and MKL read these before torch.set_num_threads.
        let n = self.threads.to_string();
        c.env("OMP_NUM_THREADS", &n).env("MKL_NUM_THREADS", &n);
        match &self.omp_wait_policy {
            Some(p) => c.env("OMP_WAIT_POLICY", p),
            None => c.env_remove("OMP_WAIT_POLICY"),
        };
        c.stdin(Stdio::null());
        c
    }

    /// Checks before any model is built that the interpreter has the packages the script needs
    /// (and, for cuda, that torch sees a GPU); `Ok(torch version)`.
    pub fn probe(&self) -> std::result::Result<String, Unavailable> {
        let mut check = String::from(
            "import torch, transformers, diffusers, safetensors; print(torch.__version__)",
        );
        if self.device == "cuda" {
            check.push_str(
                "\nif not torch.cuda.is_available(): raise SystemExit('torch sees no CUDA device')",
            );
        }
        let out = Command::new(&self.python)
            .args(["-c", &check])
            .stdin(Stdio::null())
            .output()
            .map_err(|e| {
                Unavailable(format!(
                    "cannot start {} ({e}); pass --python PATH to an interpreter with torch",
                    self.python.display()
                ))
            })?;
        if out.status.success() {
            return Ok(String::from_utf8_lossy(&out.stdout).trim().to_string());
        }
        let err = String::from_utf8_lossy(&out.stderr);
        let why = err
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("no message");
        Err(Unavailable(format!(
            "torch is not importable with {}: {}",
            self.python.display(),
            why.trim()
        )))
    }

    /// Runs the script on `checkpoint` and `inputs`; files go to `work`.
    pub fn run(
        &self,
        checkpoint: &Path,
        inputs: &Path,
        work: &Path,
        warmup: usize,
        reps: usize,
    ) -> Result<std::result::Result<TorchRun, Unavailable>> {
        let json = work.join("torch.json");
        let tensors = work.join("torch.safetensors");
        let _ = std::fs::remove_file(&json);
        let mut c = self.command();
        c.arg("--checkpoint")
            .arg(checkpoint)
            .arg("--inputs")
            .arg(inputs);
        c.arg("--warmup")
            .arg(warmup.to_string())
            .arg("--reps")
            .arg(reps.to_string());
        c.arg("--json").arg(&json).arg("--tensors").arg(&tensors);
        let status = match c.status() {
            Ok(s) => s,
            Err(e) => {
                return Ok(Err(Unavailable(format!(
                    "cannot start {} ({e}); pass --python PATH to an interpreter with torch",
                    self.python.display()
                ))));
            }
        };
        let report: Option<TorchReport> = std::fs::read_to_string(&json)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        if status.code() == Some(EXIT_UNAVAILABLE) {
            let why = report
                .and_then(|r| r.error)
                .unwrap_or_else(|| "no reason given".into());
            return Ok(Err(Unavailable(format!(
                "torch is not importable with {}: {why}",
                self.python.display()
            ))));
        }
        if !status.success() {
            bail!(
                "{} {} failed ({status})",
                self.python.display(),
                self.script.display()
            );
        }
        let report = report.with_context(|| format!("{} missing or unreadable", json.display()))?;
        let st = candle_core::safetensors::load(&tensors, &Device::Cpu)
            .with_context(|| format!("reading {}", tensors.display()))?;
        let get = |name: &str| -> Result<Vec<f32>> {
            let t = st
                .get(name)
                .with_context(|| format!("{}: no tensor {name}", tensors.display()))?;
            Ok(t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?)
        };
        Ok(Ok(TorchRun {
            embeddings: get("embeddings")?,
            eps: get("eps")?,
            actions: get("actions")?,
            report,
        }))
    }
}
