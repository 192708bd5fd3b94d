//! A writer must never wait for a reader: a reader that stops reading keeps only the newest
//! samples (safe overflow) and the writer's sends all succeed at once.

use station_ipc::Ipc;
use station_msgs::{CameraFrameHeader, Qos, Topic};

#[test]
fn a_reader_that_never_reads_gets_the_newest_samples_and_the_writer_never_fails() {
    let domain = station_ipc::resources::ScratchDomain::new("ovf");
    let settings = domain.settings.clone();
    {
        let ipc = Ipc::new("overflow_test", &settings).unwrap();
        let topic: Topic<[u8], CameraFrameHeader> = Topic::new(
            "test/overflow/v1".into(),
            Qos {
                history: 1,
                buffer: 2,
                max_subscribers: 2,
                max_publishers: 1,
            },
        );
        let publisher = ipc.slice_publisher(&topic, 4096).unwrap();
        let stalled = ipc.slice_subscriber(&topic).unwrap();
        for seq in 0..1000u64 {
            let mut loan = publisher
                .loan(4096)
                .expect("a sample is always free: readers hold none");
            loan.header_mut().seq = seq;
            loan.payload_mut().fill(seq as u8);
            assert_eq!(loan.send().unwrap(), 1, "delivered to the one reader");
        }
        assert_eq!(publisher.failures(), 0);
        // Only the newest `buffer` samples are queued; everything older was overwritten.
        let got: Vec<u64> =
            std::iter::from_fn(|| stalled.receive().unwrap().map(|s| s.user_header().seq))
                .collect();
        assert_eq!(got, vec![998, 999]);
        // A larger loan than reserved is refused and counted, never grown in the loop.
        assert!(publisher.loan(4097).is_err());
        assert_eq!(publisher.failures(), 1);
    }
}

#[test]
fn a_deep_reader_keeps_its_deeper_queue_beside_a_newest_frame_reader() {
    let domain = station_ipc::resources::ScratchDomain::new("deep");
    let settings = domain.settings.clone();
    {
        let ipc = Ipc::new("deep_queue_test", &settings).unwrap();
        let topic: Topic<[u8], CameraFrameHeader> = Topic::new(
            "test/deep/v1".into(),
            Qos {
                history: 1,
                buffer: 2,
                max_subscribers: 3,
                max_publishers: 1,
            },
        )
        .with_deep_buffer(16);
        let publisher = ipc.slice_publisher(&topic, 1024).unwrap();
        let newest = ipc.slice_subscriber(&topic).unwrap();
        let recorder = ipc.deep_slice_subscriber(&topic).unwrap();
        for seq in 0..100u64 {
            let mut loan = publisher
                .loan(1024)
                .expect("the pool holds every queue in full");
            loan.header_mut().seq = seq;
            assert_eq!(loan.send().unwrap(), 2);
        }
        assert_eq!(publisher.failures(), 0);
        let drain = |s: &station_ipc::SliceSubscriber<CameraFrameHeader>| -> Vec<u64> {
            std::iter::from_fn(|| s.receive().unwrap().map(|f| f.user_header().seq)).collect()
        };
        assert_eq!(drain(&newest), vec![98, 99]);
        assert_eq!(drain(&recorder), (84..100).collect::<Vec<_>>());
    }
}
