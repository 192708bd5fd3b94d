//! `station-cmd`: command the running station's arm and hand by hand, and watch the arm.
//!
//! It opens an iceoryx2 node of its own with the station's settings. Targets and modes are
//! requests to the executor (`executor/request`), the one writer of the robot's targets: the
//! executor holds a target set by hand (in hold mode) and answers in `executor/status`; this
//! tool then reads `arm/state` (or `hand/state`) to show the robot getting there. Error recovery
//! after a reflex goes to the arm controller itself (`arm/request`), the operator's decision that
//! the braked robot may move again. On exit it removes its own node (and the station's last file
//! only when no station runs), nothing else.

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use control_bench::{
    format_pose, load_station_with, rpy_to_quat, send_episode_event, wait_latest, with_node,
};
use station_ipc::{Ipc, shutdown};
use station_msgs::{
    ArmRequest, ArmRequestKind, ArmState, ControlMode, EpisodeEvent, EpisodeEventKind, EpisodeKind,
    ExecutorMode, ExecutorRequest, ExecutorStatus, FixedStr, HAND_ACTUATED, Pose, RequestKind,
    RequestOutcome, StagedFailure, monotonic_ns,
};
use station_rt::PeriodicTimer;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
/// The arm controller's workspace box (arm-control `WorkspaceBox::default`): targets outside are
/// clamped to it by the controller.
const WORKSPACE_MIN: [f64; 3] = [0.2, -0.5, 0.05];
const WORKSPACE_MAX: [f64; 3] = [0.8, 0.5, 0.8];

#[derive(Parser)]
#[command(
    name = "station-cmd",
    about = "Command the running station's arm and hand by hand, or watch the arm"
)]
struct Cli {
    /// The station file of the running station.
    #[arg(long, default_value = "configs/station.toml", global = true)]
    station: PathBuf,
    /// The overlay the station runs with (the orchestrator's `--overlay`).
    #[arg(long, global = true, value_name = "OVERLAY_TOML")]
    overlay: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Move the end effector to X Y Z (metres, base frame); orientation as now unless --rpy. The
    /// executor goes to hold mode and holds the target.
    #[command(allow_negative_numbers = true)]
    ArmPose {
        x: f64,
        y: f64,
        z: f64,
        /// Roll pitch yaw in radians (extrinsic x, y, z).
        #[arg(long, num_args = 3, value_names = ["R", "P", "Y"], allow_negative_numbers = true)]
        rpy: Option<Vec<f64>>,
        /// How long to watch the arm get there (the executor holds the target afterwards).
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
    },
    /// Move the end effector by DX DY DZ (metres, base frame) from where it is now.
    #[command(allow_negative_numbers = true)]
    ArmNudge {
        dx: f64,
        dy: f64,
        dz: f64,
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
    },
    /// After a reflex: clear the robot's errors (FCI error recovery) and take the arm back under
    /// torque control where it stands. The arm asks nothing of the executor; what it is sent
    /// next, it tracks.
    ArmRecover {
        /// How long to wait for the arm to leave `braked`.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
    },
    /// Send the hand `open`, `close`, or 16 actuated joint angles in radians (thumb cmc_rot
    /// cmc_flex mcp ip, then index, middle, ring, little: abd mcp pip each).
    #[command(allow_negative_numbers = true)]
    HandPose {
        #[arg(required = true, num_args = 1..=16)]
        pose: Vec<String>,
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
    },
    /// Tell the executor what to play: `teleop`, `policy` or `hold` (the live policy instance is
    /// left as it is). The executor keeps the mode across its own restart.
    Mode {
        #[arg(value_parser = ["teleop", "policy", "hold"])]
        mode: String,
    },
    /// Tell the recorder about the episode: `start`, `stop`, `success`, `failure` (label the
    /// episode recording, or the last one) or `discard`.
    Episode {
        #[command(subcommand)]
        event: EpisodeCommand,
    },
    /// Print the arm's end-effector pose, mode and state rate at 2 Hz (Ctrl-C stops).
    Watch {
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        seconds: Option<f64>,
    },
}

#[derive(Subcommand)]
enum EpisodeCommand {
    /// Start recording a new episode (a recording one is stopped first).
    Start {
        /// The task (default: the recorder's table's `task`).
        #[arg(long, default_value = "")]
        task: String,
        /// Who operates (default: the recorder's table's `operator`).
        #[arg(long, default_value = "")]
        operator: String,
        #[arg(long, value_enum, default_value_t = EpisodeKindArg::Demonstration)]
        kind: EpisodeKindArg,
        /// For a self-correction episode: the failure it starts from.
        #[arg(long, value_enum, default_value_t = StagedFailureArg::None)]
        staged_failure: StagedFailureArg,
        /// The task config (table, background, lighting, distractors) in words.
        #[arg(long, default_value = "")]
        note: String,
    },
    /// Stop recording; the episode is kept.
    Stop,
    /// Label the episode a success.
    Success {
        #[arg(long, default_value = "")]
        note: String,
    },
    /// Label the episode a failure.
    Failure {
        #[arg(long, default_value = "")]
        note: String,
    },
    /// Stop recording and mark the episode discarded (or mark the last one).
    Discard {
        #[arg(long, default_value = "")]
        note: String,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum EpisodeKindArg {
    Demonstration,
    SelfCorrection,
    PolicyRollout,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum StagedFailureArg {
    None,
    UnstableGrasp,
    NoGrasp,
    Misalignment,
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("station-cmd: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    shutdown::install().context("cannot install the Ctrl-C handler")?;
    let station = load_station_with(&cli.station, cli.overlay.as_deref())?;
    with_node(&station, "station_cmd", |ipc| match cli.command {
        Command::ArmPose {
            x,
            y,
            z,
            rpy,
            seconds,
        } => {
            let now = current_arm(ipc)?;
            let orientation = match rpy {
                Some(v) => rpy_to_quat(v[0], v[1], v[2]),
                None => now.ee_in_base.orientation_xyzw,
            };
            let target = Pose {
                position_m: [x, y, z],
                orientation_xyzw: orientation,
            };
            drive_arm(ipc, &now, target, seconds)
        }
        Command::ArmNudge {
            dx,
            dy,
            dz,
            seconds,
        } => {
            let now = current_arm(ipc)?;
            let p = now.ee_in_base.position_m;
            let target = Pose {
                position_m: [p[0] + dx, p[1] + dy, p[2] + dz],
                orientation_xyzw: now.ee_in_base.orientation_xyzw,
            };
            drive_arm(ipc, &now, target, seconds)
        }
        Command::ArmRecover { seconds } => recover_arm(ipc, &station, seconds),
        Command::HandPose { pose, seconds } => drive_hand(ipc, hand_pose(&pose)?, seconds),
        Command::Mode { mode } => set_mode(ipc, &mode),
        Command::Episode { event } => episode(ipc, event),
        Command::Watch { seconds } => watch(ipc, seconds.map(Duration::from_secs_f64)),
    })
}

fn mode_name(code: u32) -> &'static str {
    match ControlMode::from_code(code) {
        Some(ControlMode::Idle) => "idle",
        Some(ControlMode::Tracking) => "tracking",
        Some(ControlMode::Hold) => "hold",
        Some(ControlMode::Braked) => "braked",
        Some(ControlMode::Fault) => "fault",
        None => "?",
    }
}

fn current_arm(ipc: &Ipc) -> anyhow::Result<ArmState> {
    let sub = ipc.subscriber(&station_msgs::arm_state())?;
    wait_latest(&sub, Duration::from_secs(2))?.context(
        "no arm/state/v1 within 2 s: is the station up (`orchestrator up configs/station.toml`) \
         and its arm controller ready?",
    )
}

fn drive_arm(ipc: &Ipc, now: &ArmState, target: Pose, seconds: f64) -> anyhow::Result<()> {
    if !target.position_m.iter().all(|v| v.is_finite())
        || !target.orientation_xyzw.iter().all(|v| v.is_finite())
    {
        bail!("the target is not finite");
    }
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        let v = target.position_m[i];
        if !(WORKSPACE_MIN[i]..=WORKSPACE_MAX[i]).contains(&v) {
            eprintln!(
                "station-cmd: warning: {axis} = {v:.3} m is outside the controller's workspace box \
                 [{}, {}]: it will be clamped",
                WORKSPACE_MIN[i], WORKSPACE_MAX[i]
            );
        }
    }
    let states = ipc.subscriber(&station_msgs::arm_state())?;
    println!(
        "from    {}  ({})",
        format_pose(&now.ee_in_base),
        mode_name(now.mode)
    );
    println!("target  {}", format_pose(&target));
    send_request(
        ipc,
        ExecutorRequest {
            kind: RequestKind::ArmPose as u32,
            ee_target_in_base: target,
            ..Default::default()
        },
    )?;
    let start = Instant::now();
    let mut timer = PeriodicTimer::new(Duration::from_millis(500));
    let mut latest = *now;
    while start.elapsed().as_secs_f64() < seconds.max(0.0) && !shutdown::requested() {
        timer.wait();
        if let Some(s) = states.latest()? {
            latest = *s;
        }
        println!(
            "{:5.1} s  {}  ({})",
            start.elapsed().as_secs_f64(),
            format_pose(&latest.ee_in_base),
            mode_name(latest.mode)
        );
    }
    if let Some(s) = states.latest()? {
        latest = *s;
    }
    let e: f64 = latest
        .ee_in_base
        .position_m
        .iter()
        .zip(target.position_m)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        .sqrt();
    println!(
        "now     {}  ({}), {:.1} mm from the target; the executor holds it",
        format_pose(&latest.ee_in_base),
        mode_name(latest.mode),
        e * 1000.0,
    );
    Ok(())
}

/// Asks the arm to recover (resending the one request until it answers) and waits until
/// `arm/state` leaves `braked`; the arm's heartbeat says why when it does not.
fn recover_arm(ipc: &Ipc, station: &station_config::Station, seconds: f64) -> anyhow::Result<()> {
    let states = ipc.subscriber(&station_msgs::arm_state())?;
    let now = current_arm(ipc)?;
    if now.mode != ControlMode::Braked as u32 {
        println!(
            "the arm is {}, not braked: nothing to recover",
            mode_name(now.mode)
        );
        return Ok(());
    }
    let arm = station
        .services
        .iter()
        .find(|s| s.role == station_config::Role::Arm)
        .context("the station has no arm service")?;
    let beats = ipc.subscriber(&station_msgs::heartbeat(&arm.name))?;
    let errors_before = beats.latest()?.map_or(0, |b| b.errors);
    let publisher = ipc.publisher(&station_msgs::arm_request())?;
    let stamp_ns = monotonic_ns();
    let mut request = ArmRequest {
        stamp_ns,
        // The pid tells this client's requests from another's; the clock, this one's apart.
        request_id: ((u64::from(std::process::id()) << 32) | (stamp_ns & 0xffff_ffff)).max(1),
        kind: ArmRequestKind::RecoverFromReflex as u32,
        ..Default::default()
    };
    println!("arm braked; asking {} to recover", arm.name);
    let start = Instant::now();
    let mut next_send = start;
    while start.elapsed().as_secs_f64() < seconds.max(0.0) && !shutdown::requested() {
        if Instant::now() >= next_send {
            request.seq += 1;
            publisher.send(&request)?;
            next_send += REQUEST_RESEND;
        }
        if let Some(s) = states.latest()?
            && s.mode != ControlMode::Braked as u32
        {
            println!(
                "arm {} after {:.1} s: recovered, holding {}",
                mode_name(s.mode),
                start.elapsed().as_secs_f64(),
                format_pose(&s.ee_in_base)
            );
            return Ok(());
        }
        // A refusal shows as a new error in the arm's heartbeat.
        if let Some(b) = beats.latest()?
            && b.errors > errors_before
            && b.last_error.as_str().starts_with("braked: recovery")
        {
            bail!("{}: {}", arm.name, b.last_error.as_str());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let why = beats
        .latest()?
        .map(|b| b.last_error.as_str().to_string())
        .unwrap_or_default();
    bail!("the arm is still braked after {seconds} s (is its backend franka? last error: {why})")
}

/// `open`, `close`, or 16 numbers.
fn hand_pose(words: &[String]) -> anyhow::Result<[f64; HAND_ACTUATED]> {
    match words {
        [w] if w == "open" => Ok([0.0; HAND_ACTUATED]),
        // A power grasp inside every joint's range: thumb rotated and flexed, fingers curled.
        [w] if w == "close" => Ok([
            1.0, 0.6, 0.6, 0.8, // thumb: cmc_rot, cmc_flex, mcp, ip
            0.0, 1.3, 1.3, // index: abd, mcp, pip
            0.0, 1.3, 1.3, // middle
            0.0, 1.3, 1.3, // ring
            0.0, 1.3, 1.3, // little
        ]),
        _ if words.len() == HAND_ACTUATED => {
            let mut out = [0.0; HAND_ACTUATED];
            for (o, w) in out.iter_mut().zip(words) {
                *o = w
                    .parse::<f64>()
                    .with_context(|| format!("{w:?} is not a number"))?;
                if !o.is_finite() {
                    bail!("{w:?} is not finite");
                }
            }
            Ok(out)
        }
        _ => bail!(
            "hand-pose wants `open`, `close` or {HAND_ACTUATED} numbers, got {} word(s)",
            words.len()
        ),
    }
}

fn drive_hand(ipc: &Ipc, actuated: [f64; HAND_ACTUATED], seconds: f64) -> anyhow::Result<()> {
    let states = ipc.subscriber(&station_msgs::hand_state())?;
    if wait_latest(&states, Duration::from_millis(500))?.is_none() {
        eprintln!("station-cmd: warning: no hand/state/v1 yet: is a hand controller running?");
    }
    println!("hand target {actuated:.2?}");
    send_request(
        ipc,
        ExecutorRequest {
            kind: RequestKind::HandPose as u32,
            hand_rad: actuated,
            ..Default::default()
        },
    )?;
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds.max(0.0) && !shutdown::requested() {
        std::thread::sleep(Duration::from_millis(20));
    }
    match states.latest()? {
        Some(s) => {
            let worst = s
                .actuated_rad
                .iter()
                .zip(actuated)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            println!(
                "hand now {:.2?}, worst joint {worst:.3} rad from the target; the executor holds it",
                s.actuated_rad
            );
        }
        None => println!("no hand/state/v1 seen"),
    }
    Ok(())
}

fn watch(ipc: &Ipc, limit: Option<Duration>) -> anyhow::Result<()> {
    let states = ipc.subscriber(&station_msgs::arm_state())?;
    let start = Instant::now();
    let mut timer = PeriodicTimer::new(Duration::from_millis(10));
    let (mut window_start, mut count, mut gaps) = (Instant::now(), 0u64, 0u64);
    let (mut last_seq, mut latest): (Option<u64>, Option<ArmState>) = (None, None);
    while !shutdown::requested() && limit.is_none_or(|l| start.elapsed() < l) {
        while let Some(s) = states.receive()? {
            if let Some(prev) = last_seq
                && s.seq > prev + 1
            {
                gaps += s.seq - prev - 1;
            }
            last_seq = Some(s.seq);
            count += 1;
            latest = Some(*s);
        }
        if window_start.elapsed() >= Duration::from_millis(500) {
            let rate = count as f64 / window_start.elapsed().as_secs_f64();
            match &latest {
                Some(s) => println!(
                    "{}  {:<8}  {rate:7.1} Hz  age {:6.2} ms  seq {}  gaps {gaps}",
                    format_pose(&s.ee_in_base),
                    mode_name(s.mode),
                    monotonic_ns().saturating_sub(s.stamp_ns) as f64 / 1e6,
                    s.seq
                ),
                None => println!("no arm/state/v1 (is the station up?)"),
            }
            (window_start, count, gaps) = (Instant::now(), 0, 0);
        }
        timer.wait();
    }
    Ok(())
}

/// How long a request waits for the executor's answer; it is sent again every
/// [`REQUEST_RESEND`] meanwhile (the executor handles each request once).
const REQUEST_CONFIRM: Duration = Duration::from_secs(2);
const REQUEST_RESEND: Duration = Duration::from_millis(250);

/// Sends `request` (id and stamp filled in here) to the executor until its status answers it;
/// that status. A refusal is an error that says why.
fn send_request(ipc: &Ipc, mut request: ExecutorRequest) -> anyhow::Result<ExecutorStatus> {
    let publisher = ipc.publisher(&station_msgs::executor_request())?;
    let statuses = ipc.subscriber(&station_msgs::executor_status())?;
    let before = statuses.latest()?.map(|s| *s);
    request.stamp_ns = monotonic_ns();
    // The pid tells this client's requests from another's; the clock, this one's from each other.
    request.request_id = (u64::from(std::process::id()) << 32) | (request.stamp_ns & 0xffff_ffff);
    request.request_id = request.request_id.max(1);
    let start = Instant::now();
    let mut next_send = start;
    while start.elapsed() < REQUEST_CONFIRM && !shutdown::requested() {
        if Instant::now() >= next_send {
            request.seq += 1;
            if let Err(e) = publisher.send(&request) {
                eprintln!("station-cmd: request not sent: {e}");
            }
            next_send += REQUEST_RESEND;
        }
        while let Some(s) = statuses.receive()? {
            if s.request_id != request.request_id {
                continue;
            }
            let outcome = RequestOutcome::from_code(s.request_outcome);
            if outcome != Some(RequestOutcome::Taken) {
                bail!(
                    "the executor refused the request: {}",
                    outcome.map_or("unknown outcome", |o| o.label())
                );
            }
            let mode =
                |s: &ExecutorStatus| ExecutorMode::from_code(s.mode).map_or("?", |m| m.label());
            match before {
                Some(b) if b.mode != s.mode => {
                    println!("executor: {} mode -> {} mode", mode(&b), mode(&s))
                }
                _ => println!("executor: {} mode", mode(&s)),
            }
            return Ok(*s);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    bail!(
        "no executor/status/v2 answered the request within {} s: is an executor running \
         (`orchestrator status`)?",
        REQUEST_CONFIRM.as_secs()
    )
}

fn set_mode(ipc: &Ipc, name: &str) -> anyhow::Result<()> {
    let mode = match name {
        "teleop" => ExecutorMode::Teleop,
        "policy" => ExecutorMode::Policy,
        "hold" => ExecutorMode::Hold,
        other => bail!("mode {other:?}: expected teleop, policy or hold"),
    };
    let s = send_request(
        ipc,
        ExecutorRequest {
            kind: RequestKind::Mode as u32,
            mode: mode as u32,
            ..Default::default()
        },
    )?;
    println!(
        "executor in {} mode (live policy instance {}, starved {}); it keeps it across a restart",
        mode.label(),
        s.live_policy_instance,
        s.starved
    );
    Ok(())
}

/// `s` in an episode event's field of `N` bytes: refused, not cut, when it does not fit (the
/// same limit the station file's recorder table has).
fn fixed<const N: usize>(field: &str, s: &str) -> anyhow::Result<FixedStr<N>> {
    if s.len() > N {
        bail!(
            "{field}: {} bytes, at most {N} (the episode event's field)",
            s.len()
        );
    }
    Ok(FixedStr::new(s))
}

fn episode(ipc: &Ipc, command: EpisodeCommand) -> anyhow::Result<()> {
    let mut event = EpisodeEvent::default();
    let (kind, note) = match &command {
        EpisodeCommand::Start {
            task,
            operator,
            kind,
            staged_failure,
            note,
        } => {
            event.task = fixed("--task", task)?;
            event.operator = fixed("--operator", operator)?;
            event.episode_kind = match kind {
                EpisodeKindArg::Demonstration => EpisodeKind::Demonstration,
                EpisodeKindArg::SelfCorrection => EpisodeKind::SelfCorrection,
                EpisodeKindArg::PolicyRollout => EpisodeKind::PolicyRollout,
            } as u32;
            event.staged_failure = match staged_failure {
                StagedFailureArg::None => StagedFailure::None,
                StagedFailureArg::UnstableGrasp => StagedFailure::UnstableGrasp,
                StagedFailureArg::NoGrasp => StagedFailure::NoGrasp,
                StagedFailureArg::Misalignment => StagedFailure::Misalignment,
            } as u32;
            (EpisodeEventKind::Start, note.as_str())
        }
        EpisodeCommand::Stop => (EpisodeEventKind::Stop, ""),
        EpisodeCommand::Success { note } => (EpisodeEventKind::Success, note.as_str()),
        EpisodeCommand::Failure { note } => (EpisodeEventKind::Failure, note.as_str()),
        EpisodeCommand::Discard { note } => (EpisodeEventKind::Discard, note.as_str()),
    };
    event.kind = kind as u32;
    event.note = fixed("--note", note)?;
    let s = send_episode_event(ipc, event)?;
    match kind {
        EpisodeEventKind::Start => println!("recording episode {} to {}", s.episode_index, s.file),
        _ => println!("episode {}: {}", s.episode_index, kind.label()),
    }
    Ok(())
}
