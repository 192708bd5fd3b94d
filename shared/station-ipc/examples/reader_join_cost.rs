//! What a new reader costs a writer's loop. iceoryx2 connects a publisher to a subscriber that
//! appeared since its last send inside that next send (it maps the reader's queue and allocates
//! the connection's bookkeeping), so a reader that joins a 1 kHz topic, say
//! `orchestrator status --topics`, lengthens one send of the control loop by that much.
//!
//! `cargo run --release -p station-ipc --example reader_join_cost` prints the send time of the
//! plain sends and of the first send after each of 200 joins.

use station_ipc::Ipc;
use station_ipc::resources::ScratchDomain;
use station_msgs::{Qos, Topic};
use std::time::Instant;

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let domain = ScratchDomain::new("joincost");
    let ipc = Ipc::new("join_cost", &domain.settings).expect("node");
    let topic: Topic<[f64; 32]> = Topic::new(
        "bench/joincost/v1".into(),
        Qos {
            history: 1,
            buffer: 2,
            max_subscribers: 4,
            max_publishers: 1,
        },
    );
    let writer = ipc.publisher(&topic).expect("publisher");
    let (mut plain, mut after_join) = (Vec::new(), Vec::new());
    for round in 0..200 {
        let reader = ipc.subscriber(&topic).expect("subscriber");
        let t = Instant::now();
        writer.send(&[round as f64; 32]).expect("send");
        after_join.push(t.elapsed().as_secs_f64() * 1e6);
        for _ in 0..20 {
            let t = Instant::now();
            writer.send(&[round as f64; 32]).expect("send");
            plain.push(t.elapsed().as_secs_f64() * 1e6);
        }
        drop(reader);
    }
    for v in [&mut plain, &mut after_join] {
        v.sort_by(f64::total_cmp);
    }
    for (name, v) in [
        ("plain send", &plain),
        ("first send after a join", &after_join),
    ] {
        println!(
            "{name:>24}: p50 {:7.1} us  p99 {:7.1} us  max {:7.1} us  (n = {})",
            percentile(v, 0.5),
            percentile(v, 0.99),
            v[v.len() - 1],
            v.len()
        );
    }
    println!(
        "ratio of p50s: {:.0}x",
        percentile(&after_join, 0.5) / percentile(&plain, 0.5)
    );
}
