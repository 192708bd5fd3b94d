//! `wait_latest` answers "nothing" only when nothing came for the whole timeout. A reader that
//! fell behind takes the newest of several samples; the wake-ups of the others stay pending and
//! must not end its next wait early (the 1 kHz controllers would report a silent sim that never
//! was, and skip a tick).

use station_ipc::Ipc;
use station_msgs::{Qos, Topic};
use std::time::{Duration, Instant};

#[test]
fn pending_wake_ups_of_samples_already_taken_do_not_end_the_wait() {
    let domain = station_ipc::resources::ScratchDomain::new("waitlatest");
    let ipc = Ipc::new("wait_latest_test", &domain.settings).unwrap();
    let topic: Topic<u64> = Topic::new(
        "test/waitlatest/v1".into(),
        Qos {
            history: 0,
            buffer: 4,
            max_subscribers: 1,
            max_publishers: 1,
        },
    );
    let writer = ipc.publisher(&topic).unwrap();
    let reader = ipc.waiting_subscriber(&topic).unwrap();
    for v in 1..=3 {
        writer.send(&v).unwrap();
    }
    let timeout = Duration::from_millis(5);
    assert_eq!(reader.wait_latest(timeout).unwrap().map(|s| *s), Some(3));

    let waited = Instant::now();
    assert!(reader.wait_latest(timeout).unwrap().is_none());
    assert!(
        waited.elapsed() >= timeout,
        "\"nothing\" after {:?}, before the {timeout:?} timeout",
        waited.elapsed()
    );

    writer.send(&4).unwrap();
    assert_eq!(reader.wait_latest(timeout).unwrap().map(|s| *s), Some(4));
}
