//! The frame loop must not allocate. iceoryx2 0.10 itself allocates one small block per loaned
//! sample (the `Arc` of `ChunkMutSharedState` in `loan_uninit` / `loan_slice_uninit`) and frees it
//! on send; glibc serves that from its per-thread cache without a lock or a syscall. This test
//! counts every allocation of the process while the loop runs and asserts that exactly those
//! remain: one block of at most 64 bytes per published sample, all freed again.

use camera::{Grabber, open_source};
use station_config::{CameraSource, CameraSpec, PixelFormat};
use station_ipc::Ipc;
use station_rt::Tick;
use station_service::Health;

#[test]
fn grabbing_and_heartbeats_allocate_nothing_after_start() {
    let domain = station_ipc::resources::ScratchDomain::new("alloc");
    let settings = domain.settings.clone();
    let spec = CameraSpec {
        name: "alloc_test".into(),
        source: CameraSource::Synthetic,
        width: 320,
        height: 240,
        rate_hz: 30.0,
        pixel_format: PixelFormat::Rgb8,
        max_readers: 2,
        device: None,
    };
    {
        let ipc = Ipc::new("camera_alloc_test", &settings).unwrap();
        let mut health = Health::new(&ipc, "camera_alloc_test").unwrap();
        let mut grabber =
            Grabber::new(&ipc, &spec, open_source(&spec, &ipc, None).unwrap()).unwrap();
        // A reader, so frames are really delivered (and some dropped by safe overflow).
        let reader = ipc
            .slice_subscriber(&station_msgs::camera_frame("alloc_test", 2))
            .unwrap();
        let mut tick = Tick {
            deadline_ns: 1,
            lateness_ns: 10,
            skipped: 0,
            interrupted: false,
        };
        // Warm-up: first connections to the reader may set up state.
        for _ in 0..5 {
            grabber.grab(&tick, &mut health);
            while reader.receive().unwrap().is_some() {}
        }
        let (frames_before, beats_before) = (grabber.frames(), health.heartbeats_sent());
        let mut now = station_msgs::monotonic_ns();
        let allocations = allocation_counter::measure(|| {
            for i in 0..300 {
                tick.deadline_ns = now;
                grabber.grab(&tick, &mut health);
                if i % 3 == 0 {
                    let _ = reader.receive().unwrap();
                }
                // Heartbeats are due every 100 ms: space the ticks so several are published.
                now += 5_000_000;
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
        });
        let samples =
            (grabber.frames() - frames_before) + (health.heartbeats_sent() - beats_before);
        assert_eq!(grabber.frames(), 305);
        assert!(
            health.heartbeats_sent() > beats_before,
            "no heartbeat was published in the window"
        );
        assert!(samples > 300, "only {samples} samples were published");
        assert_eq!(
            allocations.count_total, 0,
            "{allocations:?} for {samples} published samples"
        );
    }
}
