//! Loaning, writing, sending and receiving through the typed layer allocate nothing once the
//! ports are open: the per-loan bookkeeping of iceoryx2 lives in the station's pool
//! (`loan_state_pool`), not on the heap. The test counts every allocation
//! its thread makes.

use station_ipc::{Ipc, loan_state_pool};
use station_msgs::{CameraFrameHeader, Qos, Topic};

const QOS: Qos = Qos {
    history: 1,
    buffer: 4,
    max_subscribers: 2,
    max_publishers: 1,
};

#[test]
fn fixed_and_slice_topics_loan_send_and_receive_without_allocating() {
    let domain = station_ipc::resources::ScratchDomain::new("loanpool");
    let settings = domain.settings.clone();
    {
        let ipc = Ipc::new("loan_pool_test", &settings).unwrap();
        let state: Topic<[f64; 16]> = Topic::new("test/loanpool/state/v1".into(), QOS);
        let frames: Topic<[u8], CameraFrameHeader> =
            Topic::new("test/loanpool/frame/v1".into(), QOS);
        let state_out = ipc.publisher(&state).unwrap();
        let state_in = ipc.waiting_subscriber(&state).unwrap();
        let frames_out = ipc.slice_publisher(&frames, 64 * 1024).unwrap();
        let frames_in = ipc.waiting_slice_subscriber(&frames).unwrap();
        // Warm-up: the first delivery to a new reader sets up its connection.
        state_out.send(&[0.0; 16]).unwrap();
        while state_in.receive().unwrap().is_some() {}
        frames_out.loan(16).unwrap().send().unwrap();
        while frames_in.receive().unwrap().is_some() {}

        let pool_before = loan_state_pool::stats();
        let mut received = 0u64;
        let allocations = allocation_counter::measure(|| {
            for seq in 0..5000u64 {
                state_out.send(&[seq as f64; 16]).unwrap();
                let mut loan = frames_out.loan(64 * 1024).unwrap();
                loan.header_mut().seq = seq;
                loan.payload_mut()[0] = seq as u8;
                loan.send().unwrap();
                // Read every other turn, so queues also overflow (safe overflow recycles samples).
                if seq % 2 == 0 {
                    while let Some(sample) = state_in.receive().unwrap() {
                        received += (sample.payload()[0] >= 0.0) as u64;
                    }
                    while let Some(sample) = frames_in.receive().unwrap() {
                        received += (sample.payload()[0] == sample.user_header().seq as u8) as u64;
                    }
                }
            }
        })
        .count_total;
        let pool_after = loan_state_pool::stats();
        assert_eq!(allocations, 0, "{allocations} allocations in 10,000 sends");
        assert!(received >= 5000, "only {received} samples were read back");
        assert_eq!(
            pool_after.pooled - pool_before.pooled,
            10_000,
            "every loan's state came from the pool"
        );
        assert_eq!(pool_after.heap_fallbacks, pool_before.heap_fallbacks);
        assert_eq!(
            pool_after.free_blocks, pool_before.free_blocks,
            "every block went back"
        );
    }
}
