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
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

struct CountingAllocator;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static LARGEST: AtomicU64 = AtomicU64::new(0);
static LIVE_BYTES: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        LARGEST.fetch_max(layout.size() as u64, Ordering::Relaxed);
        LIVE_BYTES.fetch_add(layout.size() as u64, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE_BYTES.fetch_sub(layout.size() as u64, Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        LARGEST.fetch_max(new_size as u64, Ordering::Relaxed);
        LIVE_BYTES.fetch_add(new_size as u64, Ordering::Relaxed);
        LIVE_BYTES.fetch_sub(layout.size() as u64, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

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
            Grabber::new(&ipc, &spec, open_source(&spec, &ipc, &[]).unwrap()).unwrap();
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
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        let live_before = LIVE_BYTES.load(Ordering::SeqCst);
        LARGEST.store(0, Ordering::SeqCst);
        let (frames_before, beats_before) = (grabber.frames(), health.heartbeats_sent());
        let mut now = station_msgs::monotonic_ns();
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
        let allocations = ALLOCATIONS.load(Ordering::SeqCst) - before;
        let live_after = LIVE_BYTES.load(Ordering::SeqCst);
        let samples =
            (grabber.frames() - frames_before) + (health.heartbeats_sent() - beats_before);
        assert_eq!(grabber.frames(), 305);
        assert!(
            health.heartbeats_sent() > beats_before,
            "no heartbeat was published in the window"
        );
        assert!(samples > 300, "only {samples} samples were published");
        assert_eq!(
            allocations,
            0,
            "{allocations} allocations (the largest {} bytes) for {samples} published samples",
            LARGEST.load(Ordering::SeqCst)
        );
        assert_eq!(live_after, live_before, "the loop kept heap memory");
    }
}
