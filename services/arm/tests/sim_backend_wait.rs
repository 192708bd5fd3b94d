//! The sim backend's wait for the next state: "no state" means the sim was silent for the whole
//! timeout, never a wake-up whose state the loop had already taken. (A late tick takes the newest
//! state at once and leaves its wake-up event pending; the next wait returns on that event with
//! nothing to read. Reported as "no state from the sim backend for 5 ms", this showed in
//! `orchestrator status` right after every start-up: the first tick is late, behind the ports the
//! controller opens after its first state.)

use arm::backend::{Backend, SimArm};
use station_ipc::Ipc;
use station_ipc::resources::ScratchDomain;
use station_msgs::{ArmHardwareState, monotonic_ns};
use std::time::{Duration, Instant};

const STATE_TIMEOUT: Duration = Duration::from_millis(5);

fn state(seq: u64) -> ArmHardwareState {
    ArmHardwareState {
        seq,
        stamp_ns: monotonic_ns(),
        ..Default::default()
    }
}

#[test]
fn a_wake_up_for_a_state_already_taken_waits_out_the_timeout() {
    let domain = ScratchDomain::new("armwait");
    let ipc = Ipc::new("arm_wait", &domain.settings).unwrap();
    let robot_state = ipc.publisher(&station_msgs::sim_arm_state()).unwrap();
    let mut backend = SimArm::open_arm(&ipc).unwrap();

    // The loop fell behind: three states (and three wake-ups) wait; it takes the newest.
    for seq in 1..=3 {
        robot_state.send(&state(seq)).unwrap();
    }
    let newest = backend.next_state(STATE_TIMEOUT).unwrap();
    assert_eq!(newest.map(|s| s.seq), Some(3));

    // Nothing new comes: the pending wake-ups are no state, and only the timeout ends the wait.
    let waited = Instant::now();
    assert_eq!(backend.next_state(STATE_TIMEOUT).unwrap(), None);
    assert!(
        waited.elapsed() >= STATE_TIMEOUT,
        "\"no state\" after {:?}, before the {STATE_TIMEOUT:?} timeout",
        waited.elapsed()
    );

    robot_state.send(&state(4)).unwrap();
    assert_eq!(
        backend.next_state(STATE_TIMEOUT).unwrap().map(|s| s.seq),
        Some(4)
    );
}

#[test]
fn a_state_after_a_stale_wake_up_is_returned() {
    let domain = ScratchDomain::new("armwait2");
    let ipc = Ipc::new("arm_wait2", &domain.settings).unwrap();
    let mut backend = SimArm::open_arm(&ipc).unwrap();
    // The robot's side on a thread of its own (ports stay on the thread that opened them).
    let (sent_two, two_sent) = std::sync::mpsc::channel();
    let (send_third, third_wanted) = std::sync::mpsc::channel::<()>();
    let settings = domain.settings.clone();
    let robot = std::thread::spawn(move || {
        let ipc = Ipc::new("arm_wait2_robot", &settings).unwrap();
        let robot_state = ipc.publisher(&station_msgs::sim_arm_state()).unwrap();
        robot_state.send(&state(1)).unwrap();
        robot_state.send(&state(2)).unwrap();
        sent_two.send(()).unwrap();
        third_wanted.recv().unwrap();
        std::thread::sleep(Duration::from_millis(2));
        robot_state.send(&state(3)).unwrap();
    });
    two_sent.recv().unwrap();
    assert_eq!(
        backend.next_state(STATE_TIMEOUT).unwrap().map(|s| s.seq),
        Some(2)
    );

    // State 3 comes 2 ms into the wait, after the stale wake-up of state 2.
    send_third.send(()).unwrap();
    // Generous: a loaded machine may run the robot thread late; the point is the state.
    let next = backend.next_state(Duration::from_secs(2)).unwrap();
    robot.join().unwrap();
    assert_eq!(next.map(|s| s.seq), Some(3));
}
