//! Lock-step over iceoryx2, in one process: the sim loop in a thread, a PD arm controller and a
//! hand controller in another, each answering every state. Two runs with one seed end in
//! identical states after 500 steps, with no missed tick; a silent controller makes the sim
//! count misses and step on after its timeout.

#![allow(clippy::needless_range_loop)]

use sim::{Scene, SimArgs, World};
use station_config::SimSpec;
use station_ipc::resources::ScratchDomain;
use station_ipc::{Ipc, WaitOutcome};
use station_msgs::{
    ArmHardwareState, ArmTorqueCommand, ControlMode, HandActuatorCommand, HandHardwareState,
    sim_arm_command, sim_arm_state, sim_hand_command, sim_hand_state,
};
use station_service::Health;
use std::time::Duration;

const STEPS: u64 = 500;

fn sim_thread(
    settings: station_ipc::IpcSettings,
    args: SimArgs,
) -> std::thread::JoinHandle<sim::service::LoopStats> {
    std::thread::spawn(move || {
        let ipc = Ipc::new("sim", &settings).unwrap();
        let mut health = Health::new(&ipc, "sim").unwrap();
        let mut world = World::new(args.world_config()).unwrap();
        sim::run_loop(&ipc, &mut health, &mut world, &args).unwrap()
    })
}

fn run(seed: u64, tag: &str) -> (ArmHardwareState, HandHardwareState, u64) {
    let domain = ScratchDomain::new(tag);
    // The controller's ports exist before the sim starts, so no state or command is lost.
    let ipc = Ipc::new("controller", &domain.settings).unwrap();
    let arm_state = ipc.waiting_subscriber(&sim_arm_state()).unwrap();
    let hand_state = ipc.waiting_subscriber(&sim_hand_state()).unwrap();
    let arm_cmd = ipc.publisher(&sim_arm_command()).unwrap();
    let hand_cmd = ipc.publisher(&sim_hand_command()).unwrap();
    let args = SimArgs::new(
        Scene::Bread,
        SimSpec {
            seed,
            lockstep: true,
            lockstep_hand: true,
            lockstep_timeout: Duration::from_secs(2),
            max_steps: Some(STEPS),
            ..Default::default()
        },
    );
    let sim = sim_thread(domain.settings.clone(), args);
    let target = [0.3, 0.1, 0.0, -2.0, 0.0, 2.0, 0.6];
    let (mut last_arm, mut last_hand) = (ArmHardwareState::default(), HandHardwareState::default());
    let mut seq = 0;
    while last_arm.seq < STEPS {
        let mut fresh = None;
        while let Some(s) = arm_state.receive().unwrap() {
            fresh = Some(*s.payload());
        }
        let Some(s) = fresh else {
            assert_ne!(
                arm_state.wait(Duration::from_secs(5)),
                WaitOutcome::Interrupted
            );
            continue;
        };
        // The hand state of the same step follows the arm's: wait for it.
        while last_hand.seq < s.seq {
            match hand_state.receive().unwrap() {
                Some(h) => last_hand = *h.payload(),
                None => assert_ne!(
                    hand_state.wait(Duration::from_secs(5)),
                    WaitOutcome::Interrupted
                ),
            }
        }
        last_arm = s;
        if s.seq >= STEPS {
            break;
        }
        seq += 1;
        let mut tau = [0.0; 7];
        for i in 0..7 {
            tau[i] = 80.0 * (target[i] - s.q_rad[i]) - 10.0 * s.dq_rad_s[i];
        }
        arm_cmd
            .send(&ArmTorqueCommand {
                seq,
                stamp_ns: 0,
                state_seq: s.seq,
                tau_nm: tau,
            })
            .unwrap();
        let mut htau = [0.0; 16];
        for i in 0..16 {
            htau[i] =
                0.5 * (0.4 - last_hand.actuated_rad[i]) - 0.01 * last_hand.actuated_vel_rad_s[i];
        }
        hand_cmd
            .send(&HandActuatorCommand {
                seq,
                stamp_ns: 0,
                state_seq: s.seq,
                tau_nm: htau,
            })
            .unwrap();
    }
    let stats = sim.join().unwrap();
    assert_eq!(stats.steps, STEPS);
    (last_arm, last_hand, stats.missed_ticks)
}

fn same_physics(a: &ArmHardwareState, b: &ArmHardwareState) -> bool {
    a.seq == b.seq
        && a.q_rad == b.q_rad
        && a.dq_rad_s == b.dq_rad_s
        && a.tau_measured_nm == b.tau_measured_nm
}

#[test]
fn lockstep_runs_with_one_seed_are_identical() {
    let (a1, h1, missed1) = run(21, "simls1");
    let (a2, h2, missed2) = run(21, "simls2");
    assert_eq!((missed1, missed2), (0, 0), "no tick waited out its timeout");
    assert_eq!(a1.seq, STEPS);
    assert_eq!(
        a1.applied_command_seq, STEPS,
        "every step applied the command answering it"
    );
    assert_eq!(a1.mode, ControlMode::Tracking as u32);
    assert!(same_physics(&a1, &a2), "arm states differ:\n{a1:?}\n{a2:?}");
    assert_eq!(h1.seq, STEPS);
    assert_eq!(
        (h1.joints_rad, h1.actuated_vel_rad_s),
        (h2.joints_rad, h2.actuated_vel_rad_s)
    );
    assert_eq!(h1.mode, ControlMode::Tracking as u32);
}

#[test]
fn a_silent_controller_costs_missed_ticks_not_a_hang() {
    let domain = ScratchDomain::new("simlsmiss");
    let args = SimArgs::new(
        Scene::Arm,
        SimSpec {
            seed: 0,
            lockstep: true,
            lockstep_hand: false,
            lockstep_timeout: Duration::from_millis(5),
            max_steps: Some(30),
            ..Default::default()
        },
    );
    let stats = sim_thread(domain.settings.clone(), args).join().unwrap();
    assert_eq!(stats.steps, 30);
    assert_eq!(stats.missed_ticks, 30);
}
