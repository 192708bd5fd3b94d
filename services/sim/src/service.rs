//! The `sim` service: its own arguments and its loop.
//!
//! Wall-clock mode (default): a 1 kHz absolute-deadline timer; each tick takes the newest commands,
//! steps, publishes both states. Lock-step mode (`--lockstep`, for tests): no pacing; after
//! publishing state `n` the sim sleeps on the arm command topic's event until a command with
//! `state_seq >= n` arrives (and then on the hand's too with `--lockstep-hand`), or until the
//! timeout, which counts a missed tick and steps anyway. Without `--lockstep-hand` hand commands
//! are taken as they come (deterministic only when no hand controller runs).

use crate::world::{World, WorldConfig};
use crate::{Scene, SimError};
use station_ipc::{Ipc, Publisher, Subscriber, WaitOutcome, shutdown};
use station_msgs::{
    ArmHardwareState, ArmTorqueCommand, HandActuatorCommand, HandHardwareState, SimWorldState,
    monotonic_ns, sim_arm_command, sim_arm_state, sim_hand_command, sim_hand_state,
    sim_world_state,
};
use station_rt::PeriodicTimer;
use station_service::Health;
use std::time::Duration;

/// The sim's own arguments (the station file's `args = [...]`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimArgs {
    pub scene: Scene,
    pub seed: u64,
    pub lockstep: bool,
    /// In lock-step, also wait for the hand command answering each state.
    pub lockstep_hand: bool,
    /// How long a lock-step tick waits for its command before it counts a miss and steps.
    pub lockstep_timeout: Duration,
    /// Stop after this many steps (tests, benchmarks); `None` runs until shutdown.
    pub max_steps: Option<u64>,
}

impl Default for SimArgs {
    fn default() -> Self {
        Self {
            scene: Scene::Bread,
            seed: 0,
            lockstep: false,
            lockstep_hand: false,
            lockstep_timeout: Duration::from_millis(100),
            max_steps: None,
        }
    }
}

pub const USAGE: &str = "sim args: [--scene arm|table|bread|bottles|battery] [--seed N] \
[--lockstep [--lockstep-hand] [--lockstep-timeout-ms N]] [--max-steps N]";

impl SimArgs {
    pub fn parse(args: &[String]) -> Result<Self, SimError> {
        let mut out = SimArgs::default();
        let mut it = args.iter();
        let bad = |m: String| SimError::Args(format!("{m} ({USAGE})"));
        while let Some(arg) = it.next() {
            let mut value = |flag: &str| {
                it.next()
                    .cloned()
                    .ok_or_else(|| bad(format!("{flag} needs a value")))
            };
            let number = |flag: &str, v: String| {
                v.parse::<u64>()
                    .map_err(|_| bad(format!("{flag} wants a non-negative integer, not {v:?}")))
            };
            match arg.as_str() {
                "--scene" => {
                    let v = value("--scene")?;
                    out.scene =
                        Scene::parse(&v).ok_or_else(|| bad(format!("unknown scene {v:?}")))?;
                }
                "--seed" => out.seed = number("--seed", value("--seed")?)?,
                "--lockstep" => out.lockstep = true,
                "--lockstep-hand" => out.lockstep_hand = true,
                "--lockstep-timeout-ms" => {
                    let v = value("--lockstep-timeout-ms")?;
                    out.lockstep_timeout =
                        Duration::from_millis(number("--lockstep-timeout-ms", v)?);
                }
                "--max-steps" => {
                    out.max_steps = Some(number("--max-steps", value("--max-steps")?)?)
                }
                other => return Err(bad(format!("unknown argument {other:?}"))),
            }
        }
        if out.lockstep_hand && !out.lockstep {
            return Err(bad("--lockstep-hand needs --lockstep".into()));
        }
        if out.lockstep_hand && !out.scene.has_hand() {
            return Err(bad(format!(
                "--lockstep-hand: scene {:?} has no hand",
                out.scene.name()
            )));
        }
        Ok(out)
    }

    pub fn world_config(&self) -> WorldConfig {
        WorldConfig {
            scene: self.scene,
            seed: self.seed,
        }
    }
}

/// `sim/world/state/v2` (for renderers) goes out every this many steps: 100 Hz, and with the
/// state before the first step.
pub const WORLD_STATE_EVERY_STEPS: u64 = 10;

/// Counters of one run of the loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopStats {
    pub steps: u64,
    /// Lock-step ticks that timed out waiting for their command; wall-clock deadlines skipped.
    pub missed_ticks: u64,
}

struct Ports {
    arm_state: Publisher<ArmHardwareState>,
    hand_state: Option<Publisher<HandHardwareState>>,
    world_state: Publisher<SimWorldState>,
    arm_cmd: Subscriber<ArmTorqueCommand>,
    hand_cmd: Subscriber<HandActuatorCommand>,
    arm_msg: ArmHardwareState,
    hand_msg: HandHardwareState,
    world_msg: SimWorldState,
}

impl Ports {
    fn open(ipc: &Ipc, world: &World, lockstep: bool) -> Result<Self, SimError> {
        let (arm_cmd, hand_cmd) = if lockstep {
            (
                ipc.waiting_subscriber(&sim_arm_command())?,
                ipc.waiting_subscriber(&sim_hand_command())?,
            )
        } else {
            (
                ipc.subscriber(&sim_arm_command())?,
                ipc.subscriber(&sim_hand_command())?,
            )
        };
        Ok(Self {
            arm_state: ipc.publisher(&sim_arm_state())?,
            hand_state: if world.has_hand() {
                Some(ipc.publisher(&sim_hand_state())?)
            } else {
                None
            },
            world_state: ipc.publisher(&sim_world_state())?,
            arm_cmd,
            hand_cmd,
            arm_msg: ArmHardwareState::default(),
            hand_msg: HandHardwareState::default(),
            world_msg: SimWorldState::default(),
        })
    }

    fn publish(&mut self, world: &World) {
        let now = monotonic_ns();
        world.arm_state(&mut self.arm_msg);
        self.arm_msg.stamp_ns = now;
        // A failed send is counted by the publisher and reported in the heartbeat.
        let _ = self.arm_state.send(&self.arm_msg);
        if let Some(p) = &self.hand_state
            && world.hand_state(&mut self.hand_msg)
        {
            self.hand_msg.stamp_ns = now;
            let _ = p.send(&self.hand_msg);
        }
        if world.seq().is_multiple_of(WORLD_STATE_EVERY_STEPS) {
            world.world_state(&mut self.world_msg);
            self.world_msg.stamp_ns = now;
            let _ = self.world_state.send(&self.world_msg);
        }
    }

    fn failures(&self) -> u64 {
        self.arm_state.failures()
            + self.hand_state.as_ref().map_or(0, |p| p.failures())
            + self.world_state.failures()
    }
}

/// Drains a command queue into the world; returns the highest `state_seq` seen (if any arrived).
fn drain<T: Copy + core::fmt::Debug + station_ipc::iceoryx2::prelude::ZeroCopySend>(
    sub: &Subscriber<T>,
    health: &mut Health,
    mut apply: impl FnMut(&T) -> u64,
) -> Option<u64> {
    let mut newest = None;
    loop {
        match sub.receive() {
            Ok(Some(sample)) => newest = Some(*sample.payload()),
            Ok(None) => break,
            Err(_) => {
                health.error_fmt(format_args!("{}: receive failed", sub.topic()));
                break;
            }
        }
    }
    newest.map(|cmd| apply(&cmd))
}

/// Waits (lock-step) until `sub` delivers a command answering state `seq`, or `deadline_ns`.
fn wait_answer<T: Copy + core::fmt::Debug + station_ipc::iceoryx2::prelude::ZeroCopySend>(
    sub: &Subscriber<T>,
    seq: u64,
    deadline_ns: u64,
    health: &mut Health,
    mut apply: impl FnMut(&T) -> u64,
) -> bool {
    loop {
        if drain(sub, health, &mut apply).is_some_and(|s| s >= seq) {
            return true;
        }
        let now = monotonic_ns();
        if now >= deadline_ns || shutdown::requested() {
            return false;
        }
        if sub.wait(Duration::from_nanos(deadline_ns - now)) == WaitOutcome::Interrupted {
            return false;
        }
    }
}

/// The sim loop: opens its topics, reports ready, steps until shutdown (or `max_steps`).
/// The per-step path allocates nothing.
pub fn run_loop(
    ipc: &Ipc,
    health: &mut Health,
    world: &mut World,
    args: &SimArgs,
) -> Result<LoopStats, SimError> {
    let mut ports = Ports::open(ipc, world, args.lockstep)?;
    let mut stats = LoopStats::default();
    health.set_target_rate_hz(if args.lockstep { 0.0 } else { 1000.0 });
    health.ready();
    ports.publish(world);
    let mut timer = PeriodicTimer::new(Duration::from_millis(1));
    while !shutdown::requested() && args.max_steps.is_none_or(|m| stats.steps < m) {
        let lateness_ns;
        if args.lockstep {
            let start = monotonic_ns();
            let deadline = start + args.lockstep_timeout.as_nanos() as u64;
            let seq = world.seq();
            let arm_ok = wait_answer(&ports.arm_cmd, seq, deadline, health, |c| {
                world.command_arm(c);
                c.state_seq
            });
            let hand_ok = if args.lockstep_hand {
                wait_answer(&ports.hand_cmd, seq, deadline, health, |c| {
                    world.command_hand(c);
                    c.state_seq
                })
            } else {
                drain(&ports.hand_cmd, health, |c| {
                    world.command_hand(c);
                    c.state_seq
                });
                true
            };
            if shutdown::requested() {
                break;
            }
            if !(arm_ok && hand_ok) {
                stats.missed_ticks += 1;
                health.record_deadline_misses(1);
            }
            lateness_ns = 0;
        } else {
            let tick = timer.wait();
            if tick.interrupted {
                continue;
            }
            stats.missed_ticks += tick.skipped;
            health.record_deadline_misses(tick.skipped);
            lateness_ns = tick.lateness_ns;
            drain(&ports.arm_cmd, health, |c| {
                world.command_arm(c);
                c.state_seq
            });
            drain(&ports.hand_cmd, health, |c| {
                world.command_hand(c);
                c.state_seq
            });
        }
        let t0 = monotonic_ns();
        if let Err(fault) = world.step() {
            health.error_fmt(format_args!("{fault}"));
            return Err(fault.into());
        }
        ports.publish(world);
        stats.steps += 1;
        let now = monotonic_ns();
        health.record_iteration(now - t0, lateness_ns);
        health.set_publish_failures(ports.failures());
        health.tick(now);
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(list: &[&str]) -> Result<SimArgs, SimError> {
        SimArgs::parse(&list.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    }

    #[test]
    fn parses_its_arguments() {
        let a = parse(&["--scene", "bottles", "--seed", "42", "--lockstep"]).unwrap();
        assert_eq!(a.scene, Scene::Bottles);
        assert_eq!(a.seed, 42);
        assert!(a.lockstep);
        assert_eq!(parse(&[]).unwrap(), SimArgs::default());
    }

    #[test]
    fn bad_arguments_are_clear_errors() {
        let e = parse(&["--frobnicate"]).unwrap_err().to_string();
        assert!(e.contains("unknown argument \"--frobnicate\""), "{e}");
        let e = parse(&["--scene", "kitchen"]).unwrap_err().to_string();
        assert!(e.contains("unknown scene \"kitchen\""), "{e}");
        let e = parse(&["--seed", "-3"]).unwrap_err().to_string();
        assert!(e.contains("non-negative integer"), "{e}");
        let e = parse(&["--seed"]).unwrap_err().to_string();
        assert!(e.contains("--seed needs a value"), "{e}");
        let e = parse(&["--lockstep-hand"]).unwrap_err().to_string();
        assert!(e.contains("needs --lockstep"), "{e}");
        let e = parse(&["--scene", "arm", "--lockstep", "--lockstep-hand"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("has no hand"), "{e}");
    }
}
