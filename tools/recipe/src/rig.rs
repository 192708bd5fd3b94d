//! A dry run: a plan played straight into the sim's world in this process (the hand's law and
//! the arm's impedance pipeline answering every 1 ms state, in sim time), judged by the sim's
//! task monitor. It checks an expert in seconds per episode; the episodes that count run
//! through the live station ([`crate::episode`]).

use crate::expert::Plan;
use arm_control::{
    ArmControlPipeline, CartesianTarget, ImpedanceGains, PipelineConfig, StampedTarget, Vector7,
};
use hand::{HandLaw, HandLawConfig};
use sim::{Scene, World, WorldConfig};
use station_msgs::{
    ArmHardwareState, ArmTorqueCommand, HandActuatorCommand, HandHardwareState, HandTarget,
    SimTaskOutcome, StagedFailure,
};

const STEP_NS: u64 = 1_000_000;

/// Plays `plan` on scene `scene` of `seed` (with `stage` staged on it) and returns the sim's judgement at its end.
pub fn dry_run(
    scene: Scene,
    seed: u64,
    stage: StagedFailure,
    plan: &Plan,
) -> anyhow::Result<SimTaskOutcome> {
    Ok(dry_run_watched(scene, seed, stage, plan, |_, _| {})?.0)
}

/// [`dry_run`], with `watch` shown the world after every step (sim s) and the world returned
/// as the plan left it.
pub fn dry_run_watched(
    scene: Scene,
    seed: u64,
    stage: StagedFailure,
    plan: &Plan,
    mut watch: impl FnMut(f64, &World),
) -> anyhow::Result<(SimTaskOutcome, World)> {
    let mut world = World::new(WorldConfig { scene, seed })?;
    world.stage(stage)?;
    let mut hand_state = HandHardwareState::default();
    anyhow::ensure!(
        world.hand_state(&mut hand_state),
        "scene {} has no hand",
        scene.name()
    );
    let mut arm_state = ArmHardwareState::default();
    world.arm_state(&mut arm_state);
    let mut config = PipelineConfig::default();
    // Targets are sent every tick, to be reached at once (the executor's grid is the station's).
    config.setpoints.playback_delay_ns = 0;
    let q = Vector7::from_column_slice(&arm_state.q_rad);
    let mut arm = ArmControlPipeline::new(config, &q, &Vector7::zeros())?;
    let mut law = HandLaw::new(HandLawConfig::default(), &hand_state.actuated_rad);
    let steps = (plan.duration_s() * 1000.0).ceil() as u64;
    for k in 0..steps {
        let now = world.seq() * STEP_NS;
        let (ee, hand_q) = plan.at(k as f64 / 1000.0);
        let _ = law.push_target(
            &HandTarget {
                seq: k + 1,
                stamp_ns: now,
                actuated_rad: hand_q,
            },
            now,
        );
        hand_state.stamp_ns = now;
        let out = law.tick(&hand_state);
        world.command_hand(&HandActuatorCommand {
            seq: k + 1,
            stamp_ns: now,
            state_seq: hand_state.seq,
            tau_nm: out.tau_nm,
        });
        let _ = arm.push_target(
            StampedTarget {
                stamp_ns: now,
                target: CartesianTarget::new(ee, ImpedanceGains::DEFAULT),
            },
            now,
        );
        let q = Vector7::from_column_slice(&arm_state.q_rad);
        let dq = Vector7::from_column_slice(&arm_state.dq_rad_s);
        let tau = arm.tick(now, &q, &dq, None).torque_nm;
        world.command_arm(&ArmTorqueCommand {
            seq: k + 1,
            stamp_ns: now,
            state_seq: arm_state.seq,
            tau_nm: tau,
        });
        world.step()?;
        watch(world.seq() as f64 / 1000.0, &world);
        world.hand_state(&mut hand_state);
        world.arm_state(&mut arm_state);
    }
    let mut out = SimTaskOutcome::default();
    world.task_outcome(&mut out);
    Ok((out, world))
}
