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
    ArmHardwareState, ArmTorqueCommand, HandActuatorCommand, HandHardwareState, SimTaskOutcome,
    SimWorldState, monotonic_ns, sim_arm_command, sim_arm_state, sim_hand_command, sim_hand_state,
    sim_task_outcome, sim_world_state,
};
use station_rt::PeriodicTimer;
use station_service::Health;
use station_service::lifecycle::{self, Lifecycle};
use std::time::Duration;

/// What the sim runs: the station's scene and its `[service.sim]` table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimArgs {
    pub scene: Scene,
    pub table: SimSpec,
}

impl Default for SimArgs {
    fn default() -> Self {
        Self::new(Scene::Bread, SimSpec::default())
    }
}

impl SimArgs {
    pub fn new(scene: Scene, table: SimSpec) -> Self {
        Self { scene, table }
    }

    /// From the station file (which checked the scene is set and has a hand where the hand
    /// lock-step needs one).
    pub fn from_station(station: &Station, spec: &ServiceSpec) -> Result<Self, SimError> {
        let scene = station.scene.ok_or_else(|| {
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
        Ok(Self::new(scene, table))
    }

    pub fn world_config(&self) -> WorldConfig {
        WorldConfig {
            scene: self.scene,
            seed: self.table.seed,
        }
    }
}

/// `sim/world/state/v2` (for renderers) goes out every this many steps: 100 Hz, and with the
/// state before the first step.
pub const WORLD_STATE_EVERY_STEPS: u64 = SimWorldState::EVERY_STEPS;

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
    outcome: Publisher<SimTaskOutcome>,
    arm_cmd: Subscriber<ArmTorqueCommand>,
    hand_cmd: Subscriber<HandActuatorCommand>,
    arm_msg: ArmHardwareState,
    hand_msg: HandHardwareState,
    world_msg: SimWorldState,
    outcome_msg: SimTaskOutcome,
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
            outcome: ipc.publisher(&sim_task_outcome())?,
            arm_cmd,
            hand_cmd,
            arm_msg: ArmHardwareState::default(),
            hand_msg: HandHardwareState::default(),
            world_msg: SimWorldState::default(),
            outcome_msg: SimTaskOutcome::default(),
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
        if world.seq().is_multiple_of(SimTaskOutcome::EVERY_STEPS) {
            world.task_outcome(&mut self.outcome_msg);
            self.outcome_msg.stamp_ns = now;
            let _ = self.outcome.send(&self.outcome_msg);
        }
    }

    fn failures(&self) -> u64 {
        self.arm_state.failures()
            + self.hand_state.as_ref().map_or(0, |p| p.failures())
            + self.world_state.failures()
            + self.outcome.failures()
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

/// The sim on its topics, run by [`lifecycle::run`]: active from the first published state,
/// one step per [`Lifecycle::process`]. The per-step path allocates nothing.
pub struct SimLoop<'w> {
    ports: Ports,
    world: &'w mut World,
    table: SimSpec,
    timer: PeriodicTimer,
    stats: LoopStats,
}

impl<'w> SimLoop<'w> {
    /// Opens the sim's topics (configure).
    pub fn new(ipc: &Ipc, world: &'w mut World, table: &SimSpec) -> Result<Self, SimError> {
        Ok(Self {
            ports: Ports::open(ipc, world, table.lockstep)?,
            world,
            table: table.clone(),
            timer: PeriodicTimer::new(Duration::from_millis(1)),
            stats: LoopStats::default(),
        })
    }

    pub fn stats(&self) -> LoopStats {
        self.stats
    }

    /// Lock-step: waits for the commands answering the last state. False when shutdown came
    /// first (nothing is stepped then).
    fn take_lockstep_commands(&mut self, health: &mut Health) -> bool {
        let world = &mut *self.world;
        let deadline = monotonic_ns() + self.table.lockstep_timeout.as_nanos() as u64;
        let seq = world.seq();
        let arm_ok = wait_answer(&self.ports.arm_cmd, seq, deadline, health, |c| {
            world.command_arm(c);
            c.state_seq
        });
        let hand_ok = if self.table.lockstep_hand {
            wait_answer(&self.ports.hand_cmd, seq, deadline, health, |c| {
                world.command_hand(c);
                c.state_seq
            })
        } else {
            drain(&self.ports.hand_cmd, health, |c| {
                world.command_hand(c);
                c.state_seq
            });
            true
        };
        if shutdown::requested() {
            return false;
        }
        if !(arm_ok && hand_ok) {
            self.stats.missed_ticks += 1;
            health.record_deadline_misses(1);
        }
        true
    }
}

impl Lifecycle for SimLoop<'_> {
    type Error = SimError;

    fn target_rate_hz(&self) -> f64 {
        if self.table.lockstep { 0.0 } else { 1000.0 }
    }

    /// The state before the first step goes out, and the 1 kHz grid starts, as the sim
    /// becomes active.
    fn activate(&mut self, _health: &mut Health) -> Result<(), SimError> {
        self.ports.publish(self.world);
        self.timer = PeriodicTimer::new(Duration::from_millis(1));
        Ok(())
    }

    fn process(&mut self, health: &mut Health) -> Result<(), SimError> {
        let lateness_ns = if self.table.lockstep {
            if !self.take_lockstep_commands(health) {
                return Ok(());
            }
            0
        } else {
            let tick = self.timer.wait();
            if tick.interrupted {
                return Ok(());
            }
            self.stats.missed_ticks += tick.skipped;
            health.record_deadline_misses(tick.skipped);
            let world = &mut *self.world;
            drain(&self.ports.arm_cmd, health, |c| {
                world.command_arm(c);
                c.state_seq
            });
            drain(&self.ports.hand_cmd, health, |c| {
                world.command_hand(c);
                c.state_seq
            });
            tick.lateness_ns
        };
        let t0 = monotonic_ns();
        if let Err(fault) = self.world.step() {
            return Err(fault.into());
        }
        self.ports.publish(self.world);
        self.stats.steps += 1;
        let now = monotonic_ns();
        health.record_iteration(now - t0, lateness_ns);
        health.set_publish_failures(self.ports.failures());
        health.tick(now);
        Ok(())
    }

    fn finished(&self) -> bool {
        self.table.max_steps.is_some_and(|m| self.stats.steps >= m)
    }
}

/// The sim service: opens its topics and runs them through the lifecycle until shutdown (or
/// `max_steps`).
pub fn run_loop(
    ipc: &Ipc,
    health: &mut Health,
    world: &mut World,
    args: &SimArgs,
) -> Result<LoopStats, SimError> {
    let mut sim = SimLoop::new(ipc, world, &args.table)?;
    lifecycle::run(health, &mut sim)?;
    Ok(sim.stats())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_sets_the_run() {
        let spec = SimSpec {
            seed: 42,
            lockstep: true,
            max_steps: Some(7),
            ..SimSpec::default()
        };
        let a = SimArgs::new(Scene::Bottles, spec);
        assert_eq!(
            (
                a.scene,
                a.world_config().seed,
                a.table.lockstep,
                a.table.max_steps
            ),
            (Scene::Bottles, 42, true, Some(7))
        );
        assert_eq!(SimArgs::default().scene, Scene::Bread);
    }
}
