//! The `sim` service: its settings (`[station] scene`, `[service.sim]`) and its loop.
//!
//! Wall-clock mode (default): a 1 kHz absolute-deadline timer; each tick takes the newest commands,
//! steps, publishes both states. Lock-step mode (`lockstep = true`, for tests): no pacing; after
//! publishing state `n` the sim sleeps on the arm command topic's event until a command with
//! `state_seq >= n` arrives (and then on the hand's too with `lockstep_hand`), or until the
//! timeout, which counts a missed tick and steps anyway. Without `lockstep_hand` hand commands
//! are taken as they come (deterministic only when no hand controller runs).

use crate::world::{World, WorldConfig};
use crate::{Scene, SimError};
use station_config::{ServiceSpec, SimSpec, Station};
use station_ipc::{Ipc, Publisher, Subscriber, WaitOutcome, shutdown};
use station_msgs::{
    ArmHardwareState, ArmTorqueCommand, HandActuatorCommand, HandHardwareState, SimWorldState,
    monotonic_ns, sim_arm_command, sim_arm_state, sim_hand_command, sim_hand_state,
    sim_world_state,
};
use station_rt::PeriodicTimer;
use station_service::Health;
use std::time::Duration;

/// What the sim runs: the station's scene and its `[service.sim]` table.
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
        Self::new(Scene::Bread, &SimSpec::default())
    }
}

/// The sim's scene for the station file's (in `sim-scene`, which the sim cameras share).
pub use sim_scene::model::scene_of;

impl SimArgs {
    pub fn new(scene: Scene, spec: &SimSpec) -> Self {
        Self {
            scene,
            seed: spec.seed,
            lockstep: spec.lockstep,
            lockstep_hand: spec.lockstep_hand,
            lockstep_timeout: spec.lockstep_timeout,
            max_steps: spec.max_steps,
        }
    }

    /// From the station file (which checked the scene is set and has a hand where the hand
    /// lock-step needs one).
    pub fn from_station(station: &Station, spec: &ServiceSpec) -> Result<Self, SimError> {
        let scene = station.scene.map(scene_of).ok_or_else(|| {
            SimError::Args(format!(
                "{}: the station sets no scene",
                station.path.display()
            ))
        })?;
        let table = spec.sim.clone().unwrap_or_default();
        if table.lockstep_hand && !scene.has_hand() {
            return Err(SimError::Args(format!(
                "{}: service {}: lockstep_hand: scene {:?} has no hand",
                station.path.display(),
                spec.name,
                scene.name()
            )));
        }
        Ok(Self::new(scene, &table))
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

    #[test]
    fn every_station_scene_is_a_sim_scene_of_the_same_name() {
        for scene in station_config::Scene::ALL {
            assert_eq!(scene_of(scene).name(), scene.name());
        }
        assert_eq!(station_config::Scene::ALL.len(), Scene::ALL.len());
    }

    #[test]
    fn the_table_sets_the_run() {
        let spec = SimSpec {
            seed: 42,
            lockstep: true,
            max_steps: Some(7),
            ..SimSpec::default()
        };
        let a = SimArgs::new(Scene::Bottles, &spec);
        assert_eq!(
            (a.scene, a.seed, a.lockstep, a.max_steps),
            (Scene::Bottles, 42, true, Some(7))
        );
        assert_eq!(SimArgs::default().scene, Scene::Bread);
    }
}
