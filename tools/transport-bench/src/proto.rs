//! The control channel between the parent (sender) and the receiver child: JSON lines over a
//! Unix socket. A second socket carries the 1-byte acks of flat-out runs.

use crate::transport::{Job, Kind};
use anyhow::{Context, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use station_rt::LatencyHistogram;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;

#[derive(Debug, Serialize, Deserialize)]
pub enum Request {
    Run(Job),
    Quit,
}

#[derive(Debug, Serialize, Deserialize)]
pub enum Reply {
    Ready,
    /// One result per lane, in the job's lane order.
    Done(Vec<LaneResult>),
    Failed(String),
}

/// Percentiles of one histogram, in ns.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Pcts {
    pub count: u64,
    pub p50: u64,
    pub p90: u64,
    pub p99: u64,
    pub p999: u64,
    pub max: u64,
}

impl Pcts {
    pub fn of(h: &LatencyHistogram) -> Self {
        Self {
            count: h.count(),
            p50: h.quantile_ns(0.5),
            p90: h.quantile_ns(0.9),
            p99: h.quantile_ns(0.99),
            p999: h.quantile_ns(0.999),
            max: h.max_ns(),
        }
    }
}

/// What the receiver saw of one lane of one run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LaneResult {
    pub kind: Kind,
    /// Data messages received, warm-up included.
    pub received: u64,
    /// This run alone.
    pub round: Pcts,
    /// Every round of this point and transport so far, merged (the child keeps the histograms).
    pub merged: Pcts,
    pub clamped: u64,
}

pub struct Control {
    reader: BufReader<UnixStream>,
    writer: UnixStream,
    line: String,
}

impl Control {
    pub fn new(stream: UnixStream) -> Result<Self> {
        Ok(Self {
            reader: BufReader::new(stream.try_clone()?),
            writer: stream,
            line: String::new(),
        })
    }

    pub fn send<T: Serialize>(&mut self, msg: &T) -> Result<()> {
        let mut text = serde_json::to_string(msg)?;
        text.push('\n');
        self.writer
            .write_all(text.as_bytes())
            .context("control write")
    }

    pub fn recv<T: DeserializeOwned>(&mut self) -> Result<T> {
        self.line.clear();
        let n = self
            .reader
            .read_line(&mut self.line)
            .context("control read")?;
        anyhow::ensure!(n > 0, "control channel closed by the other process");
        serde_json::from_str(&self.line)
            .with_context(|| format!("bad control message {:?}", self.line))
    }

    pub fn stream(&self) -> &UnixStream {
        &self.writer
    }
}
