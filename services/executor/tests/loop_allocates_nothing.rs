//! The executor's fixed-rate tick allocates nothing: states in, the policy's request out, its
//! chunk in between ticks and played at once, targets and status out. The test runs the grid at
//! 200 Hz (the scheduler does not care about the rate) and plays arm, hand and policy in the same
//! thread, counting every allocation that thread makes over 400 ticks.

use action_repr::{encode_action_row, isometry_from_pose, pose_from_isometry};
use executor::{Blend, Executor, SchedulerConfig};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use station_ipc::Ipc;
use station_ipc::resources::ScratchDomain;
use station_msgs::{
    ActionChunk, ArmState, CHUNK_ACTIONS, ExecutorMode, HandState, arm_state, arm_target,
    executor_status, hand_state, hand_target, monotonic_ns, policy_chunk, policy_request,
};
use station_service::Health;
use std::cell::Cell;
use std::time::Duration;

const PERIOD: Duration = Duration::from_millis(5);

fn observed() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.45, 0.05, 0.35),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.2),
    )
}

#[test]
fn an_executor_tick_allocates_nothing() {
    let domain = ScratchDomain::new("execalloc");
    let ipc = Ipc::new("exec_alloc", &domain.settings).unwrap();
    let mut health = Health::new(&ipc, "exec_alloc").unwrap();
    let arm_states = ipc.publisher(&arm_state()).unwrap();
    let hand_states = ipc.publisher(&hand_state()).unwrap();
    let requests = ipc.subscriber(&policy_request()).unwrap();
    let chunks = ipc.publisher(&policy_chunk()).unwrap();
    let arm_targets = ipc.subscriber(&arm_target()).unwrap();
    let hand_targets = ipc.subscriber(&hand_target()).unwrap();
    let statuses = ipc.subscriber(&executor_status()).unwrap();
    let config = SchedulerConfig {
        period_ns: PERIOD.as_nanos() as u64,
        mode: ExecutorMode::Policy,
        blend: Blend::Linear,
        ..Default::default()
    };
    let mut executor = Executor::new(&ipc, config).unwrap();
    let base = pose_from_isometry(&observed());
    let base_iso = isometry_from_pose(&base).unwrap();
    let row = encode_action_row(&base_iso, &observed(), &[0.1; 16]);

    let mut chunk_seq = 0u64;
    let mut tick_ns = monotonic_ns();
    let (answered, targets) = (Cell::new(0u64), Cell::new(0u64));
    // One turn of the grid: states in, tick, answer a request with a chunk, take it.
    let mut turn = |executor: &mut Executor, health: &mut Health| {
        tick_ns += PERIOD.as_nanos() as u64;
        let now = monotonic_ns();
        if tick_ns > now {
            std::thread::sleep(Duration::from_nanos(tick_ns - now));
        }
        let stamp_ns = monotonic_ns();
        let _ = arm_states.send(&ArmState {
            stamp_ns,
            ee_in_base: base,
            ..Default::default()
        });
        let _ = hand_states.send(&HandState {
            stamp_ns,
            ..Default::default()
        });
        executor.step(tick_ns, health).unwrap();
        health.tick(monotonic_ns());
        while let Some(request) = requests.receive().unwrap() {
            chunk_seq += 1;
            let mut chunk = ActionChunk {
                seq: chunk_seq,
                stamp_ns: monotonic_ns(),
                request_seq: request.seq,
                policy_instance: 1,
                base_ee_in_base: base,
                first_action_ns: request.first_action_ns,
                action_period_ns: request.action_period_ns,
                ..Default::default()
            };
            for i in 0..CHUNK_ACTIONS {
                chunk.actions[i] = row;
            }
            chunks.send(&chunk).unwrap();
            answered.set(answered.get() + 1);
            executor.between_ticks(tick_ns, health).unwrap();
        }
        while arm_targets.receive().unwrap().is_some() {
            targets.set(targets.get() + 1);
        }
        while hand_targets.receive().unwrap().is_some() {}
        while statuses.receive().unwrap().is_some() {}
    };
    // Warm-up: every writer sends once (iceoryx2 connects a writer to a new reader inside its
    // next send), the heartbeat included.
    for _ in 0..40 {
        turn(&mut executor, &mut health);
    }
    let (answered_before, beats_before) = (answered.get(), health.heartbeats_sent());
    let ticks = 400;
    let allocations = allocation_counter::measure(|| {
        for _ in 0..ticks {
            turn(&mut executor, &mut health);
        }
    })
    .count_total;
    let answered = answered.get() - answered_before;
    assert!(answered >= 8, "only {answered} requests were answered");
    assert!(targets.get() >= ticks, "{} arm targets", targets.get());
    assert!(
        health.heartbeats_sent() > beats_before,
        "heartbeats went out"
    );
    let status = executor.last_output().unwrap().status;
    assert_eq!(status.mode, ExecutorMode::Policy as u32);
    assert_eq!(allocations, 0, "{allocations} allocations in {ticks} ticks");
}
