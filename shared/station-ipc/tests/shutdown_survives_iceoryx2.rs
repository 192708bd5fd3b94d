//! iceoryx2 installs its own SIGTERM handler when it first zeroes shared memory; our shutdown
//! path must still see the signal after ports are opened.

use station_ipc::{Ipc, shutdown};
use station_msgs::{Qos, Topic};

#[test]
fn sigterm_sets_the_shutdown_flag_after_ports_are_opened() {
    shutdown::install().unwrap();
    let domain = station_ipc::resources::ScratchDomain::new("sig");
    let settings = domain.settings.clone();
    {
        let ipc = Ipc::new("shutdown_test", &settings).unwrap();
        let topic: Topic<[u8], station_msgs::CameraFrameHeader> = Topic::new(
            "test/frames/v1".into(),
            Qos {
                history: 1,
                buffer: 2,
                max_subscribers: 2,
                max_publishers: 1,
            },
        );
        let publisher = ipc.slice_publisher(&topic, 1 << 20).unwrap();
        let _subscriber = ipc.slice_subscriber(&topic).unwrap();
        let mut loan = publisher.loan(1 << 20).unwrap();
        loan.payload_mut()[0] = 1;
        loan.send().unwrap();
        assert!(!shutdown::requested());
        nix::sys::signal::raise(nix::sys::signal::Signal::SIGTERM).unwrap();
        assert!(shutdown::requested(), "SIGTERM did not reach our handler");
        assert_eq!(shutdown::signal(), Some(nix::sys::signal::Signal::SIGTERM));
    }
}
