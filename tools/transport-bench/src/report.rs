//! The table on stdout, out/transport.json, out/transport.md and out/transport.svg.

use crate::bench::{PAYLOADS, PointResult, Settings};
use crate::transport::{Kind, Mode, Rate, WARMUP};
use anyhow::{Context, Result};
use plotters::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

const US: f64 = 1e3;

#[derive(Serialize)]
struct Row {
    transport: Kind,
    mode: Mode,
    rate: Rate,
    payload_bytes: usize,
    /// All rounds merged, like every percentile here: what the ratios use.
    p50_us: f64,
    p90_us: f64,
    p99_us: f64,
    p999_us: f64,
    max_us: f64,
    round_p50_us: Vec<f64>,
    samples: u64,
    sent: u64,
    received: u64,
    lost: u64,
    ack_timeouts: u64,
    clamped: u64,
    send_call_p50_us: f64,
}

#[derive(Serialize)]
struct Ratio {
    payload_bytes: usize,
    mode: Mode,
    rate: Rate,
    typed_over_raw_p50: f64,
    /// The same ratio within each round (typed and raw shared each round's run message by
    /// message): how much it scatters.
    typed_over_raw_round_p50s: Vec<f64>,
    /// Our wrapper alone: typed over the raw calls on the station's service type.
    typed_over_rawstation_p50: f64,
    /// The service type alone: the raw calls on ours over the raw calls on the stock one.
    rawstation_over_raw_p50: f64,
    uds_over_typed_p50: f64,
}

#[derive(Serialize)]
struct Acceptance {
    /// Our layer's p50 within 1.1x of raw iceoryx2 at every payload (busy-poll, both rates).
    typed_within_1_1x_of_raw_busy: bool,
    worst_typed_over_raw_busy: f64,
    /// The same over blocking points, reported but not part of the bar (wake-up noise dominates).
    worst_typed_over_raw_blocking: f64,
    /// At 900 KiB busy-poll, the socket at least 100x slower than our layer (both rates).
    uds_at_least_100x_typed_at_900k_busy: bool,
    uds_over_typed_900k_busy: Vec<f64>,
}

#[derive(Serialize)]
struct Report {
    seconds_per_run: f64,
    rounds: usize,
    warmup_samples_discarded: u64,
    flat_out_ack: &'static str,
    cpu_wakeup_latency: String,
    payloads: Vec<usize>,
    results: Vec<Row>,
    ratios: Vec<Ratio>,
    acceptance: Acceptance,
}

fn row(r: &PointResult) -> Row {
    let us = |ns: u64| ns as f64 / US;
    Row {
        transport: r.kind,
        mode: r.mode,
        rate: r.rate,
        payload_bytes: r.payload,
        p50_us: us(r.merged.p50),
        p90_us: us(r.merged.p90),
        p99_us: us(r.merged.p99),
        p999_us: us(r.merged.p999),
        max_us: us(r.merged.max),
        round_p50_us: r.round_p50_ns.iter().map(|&n| us(n)).collect(),
        samples: r.merged.count,
        sent: r.sent,
        received: r.received,
        lost: r.sent.saturating_sub(r.received),
        ack_timeouts: r.ack_timeouts,
        clamped: r.clamped,
        send_call_p50_us: us(r.send_call.quantile_ns(0.5)),
    }
}

fn size_name(bytes: usize) -> String {
    match bytes {
        b if b >= 1 << 20 && b % (1 << 20) == 0 => format!("{} MiB", b >> 20),
        b if b >= 1024 => format!("{:.0} KiB", b as f64 / 1024.0),
        b => format!("{b} B"),
    }
}

fn find(rows: &[Row], kind: Kind, mode: Mode, rate: Rate, payload: usize) -> Option<&Row> {
    rows.iter().find(|r| {
        r.transport == kind && r.mode == mode && r.rate == rate && r.payload_bytes == payload
    })
}

fn ratios(rows: &[Row]) -> Vec<Ratio> {
    let mut out = Vec::new();
    for payload in PAYLOADS {
        for mode in [Mode::Busy, Mode::Blocking] {
            for rate in [Rate::Khz1, Rate::Flat] {
                let row = |k| find(rows, k, mode, rate, payload);
                if let (Some(t), Some(r), Some(s), Some(u)) = (
                    row(Kind::Typed),
                    row(Kind::Raw),
                    row(Kind::RawStation),
                    row(Kind::Uds),
                ) {
                    out.push(Ratio {
                        payload_bytes: payload,
                        mode,
                        rate,
                        typed_over_raw_p50: t.p50_us / r.p50_us,
                        typed_over_raw_round_p50s: t
                            .round_p50_us
                            .iter()
                            .zip(&r.round_p50_us)
                            .map(|(t, r)| t / r)
                            .collect(),
                        typed_over_rawstation_p50: t.p50_us / s.p50_us,
                        rawstation_over_raw_p50: s.p50_us / r.p50_us,
                        uds_over_typed_p50: u.p50_us / t.p50_us,
                    });
                }
            }
        }
    }
    out
}

fn acceptance(ratios: &[Ratio]) -> Acceptance {
    let worst = |mode| {
        ratios
            .iter()
            .filter(|r| r.mode == mode)
            .map(|r| r.typed_over_raw_p50)
            .fold(0.0, f64::max)
    };
    let at_900k: Vec<f64> = ratios
        .iter()
        .filter(|r| r.mode == Mode::Busy && r.payload_bytes == 921_600)
        .map(|r| r.uds_over_typed_p50)
        .collect();
    Acceptance {
        typed_within_1_1x_of_raw_busy: worst(Mode::Busy) <= 1.1,
        worst_typed_over_raw_busy: worst(Mode::Busy),
        worst_typed_over_raw_blocking: worst(Mode::Blocking),
        uds_at_least_100x_typed_at_900k_busy: !at_900k.is_empty()
            && at_900k.iter().all(|&r| r >= 100.0),
        uds_over_typed_900k_busy: at_900k,
    }
}

/// Rows as a Markdown table (also printed: it reads fine as plain text).
fn markdown(report: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| payload | mode | rate | transport | p50 us | p90 us | p99 us | p99.9 us | max us | round p50s us | samples | lost | send() p50 us |"
    );
    let _ = writeln!(
        s,
        "|---|---|---|---|---:|---:|---:|---:|---:|---|---:|---:|---:|"
    );
    for r in &report.results {
        let rounds: Vec<String> = r.round_p50_us.iter().map(|v| format!("{v:.2}")).collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.2} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} | {} | {:.2} |",
            size_name(r.payload_bytes),
            r.mode.name(),
            r.rate.name(),
            r.transport.name(),
            r.p50_us,
            r.p90_us,
            r.p99_us,
            r.p999_us,
            r.max_us,
            rounds.join(" / "),
            r.samples,
            r.lost,
            r.send_call_p50_us
        );
    }
    let _ = writeln!(
        s,
        "\n| payload | mode | rate | typed/raw p50 | per round | typed/rawstation | rawstation/raw | uds/typed p50 |"
    );
    let _ = writeln!(s, "|---|---|---|---:|---|---:|---:|---:|");
    for r in &report.ratios {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.2} | {} | {:.2} | {:.2} | {:.0} |",
            size_name(r.payload_bytes),
            r.mode.name(),
            r.rate.name(),
            r.typed_over_raw_p50,
            r.typed_over_raw_round_p50s
                .iter()
                .map(|v| format!("{v:.2}"))
                .collect::<Vec<_>>()
                .join(" / "),
            r.typed_over_rawstation_p50,
            r.rawstation_over_raw_p50,
            r.uds_over_typed_p50
        );
    }
    let a = &report.acceptance;
    let _ = writeln!(
        s,
        "\nAcceptance: typed within 1.1x of raw (busy-poll, every payload): {} (worst {:.2}; blocking worst {:.2}). \
         Socket >= 100x typed at 900 KiB busy-poll: {} ({}).",
        if a.typed_within_1_1x_of_raw_busy {
            "PASS"
        } else {
            "FAIL"
        },
        a.worst_typed_over_raw_busy,
        a.worst_typed_over_raw_blocking,
        if a.uds_at_least_100x_typed_at_900k_busy {
            "PASS"
        } else {
            "FAIL"
        },
        a.uds_over_typed_900k_busy
            .iter()
            .map(|r| format!("{r:.0}x"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let _ = writeln!(
        s,
        "\nEvery percentile merges all rounds ({} rounds of {} s per transport and point, first {} samples of each transport's run dropped). \
         typed, rawstation and raw share each run, taking turns message by message; the socket runs alone right after. \
         CPU wake-up latency: {}. Tails on a shared VM are hypervisor noise: compare within this run only.",
        report.rounds,
        report.seconds_per_run,
        report.warmup_samples_discarded,
        report.cpu_wakeup_latency
    );
    s
}

fn svg(path: &Path, rows: &[Row]) -> Result<()> {
    let points: Vec<&Row> = rows.iter().filter(|r| r.rate == Rate::Khz1).collect();
    let lo = points
        .iter()
        .map(|r| r.p50_us)
        .fold(f64::MAX, f64::min)
        .max(0.01);
    let hi = points
        .iter()
        .map(|r| r.p50_us)
        .fold(0.0, f64::max)
        .max(lo * 10.0);
    let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "one-way p50 latency at 1 kHz (two processes, two cores)",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d((40f64..8e6).log_scale(), (lo / 2.0..hi * 2.0).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("payload (bytes)")
        .y_desc("p50 (us)")
        .x_label_formatter(&|v| size_name(*v as usize))
        .y_label_formatter(&|v| format!("{v}"))
        .draw()?;
    let styles = [
        (Kind::Typed, Mode::Busy, RED),
        (Kind::Raw, Mode::Busy, BLUE),
        (Kind::Uds, Mode::Busy, GREEN),
        (Kind::Typed, Mode::Blocking, MAGENTA),
        (Kind::Raw, Mode::Blocking, CYAN),
        (Kind::Uds, Mode::Blocking, BLACK),
    ];
    for (kind, mode, color) in styles {
        let line: Vec<(f64, f64)> = PAYLOADS
            .iter()
            .filter_map(|&p| {
                find(rows, kind, mode, Rate::Khz1, p).map(|r| (p as f64, r.p50_us.max(lo / 2.0)))
            })
            .collect();
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))?
            .label(format!("{} {}", kind.name(), mode.name()))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        chart.draw_series(line.into_iter().map(|p| Circle::new(p, 3, color.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

pub fn write(out: &Path, settings: &Settings, results: &[PointResult]) -> Result<()> {
    let rows: Vec<Row> = results.iter().map(row).collect();
    let ratios = ratios(&rows);
    let acceptance = acceptance(&ratios);
    let report = Report {
        seconds_per_run: settings.seconds,
        rounds: settings.rounds,
        warmup_samples_discarded: WARMUP,
        flat_out_ack: "1-byte ack per message on a second Unix stream socket, receiver to sender",
        cpu_wakeup_latency: settings.cpu_wakeup_latency.clone(),
        payloads: PAYLOADS.to_vec(),
        results: rows,
        ratios,
        acceptance,
    };
    let md = format!("{}\n\n{}", bench_machine::Machine::now(), markdown(&report));
    println!("{md}");
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    std::fs::write(
        out.join("transport.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    std::fs::write(
        out.join("transport.md"),
        format!("# transport-bench\n\n{md}"),
    )?;
    svg(&out.join("transport.svg"), &report.results).context("transport.svg")?;
    eprintln!(
        "wrote {0}/transport.json, {0}/transport.md, {0}/transport.svg",
        out.display()
    );
    Ok(())
}
