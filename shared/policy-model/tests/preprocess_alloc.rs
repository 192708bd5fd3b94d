//! Preprocessing a frame with a prepared FramePreprocessor allocates nothing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use policy_model::preprocess::ImagePreprocess;
use station_msgs::PixelFormat;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

/// Counts this thread's allocations (tests run on several threads).
struct Counting;

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCATIONS.with(|a| a.get())
}

#[test]
fn run_allocates_nothing() {
    for (w, h, format) in [
        (224, 224, PixelFormat::Rgb8),
        (640, 480, PixelFormat::Bgr8),
        (160, 120, PixelFormat::Gray8),
    ] {
        let pre = ImagePreprocess::default();
        let p = pre.for_frame(w, h).unwrap();
        let stride = w * format.bytes_per_pixel();
        let frame: Vec<u8> = (0..stride * h).map(|i| (i * 7 % 251) as u8).collect();
        let mut out = vec![0.0f32; pre.output_len()];
        let before = allocations();
        p.run(&frame, w, h, stride, format, &mut out).unwrap();
        assert_eq!(allocations(), before, "{w}x{h} {format:?}");
        // The counter does see allocations (the test could fail).
        let _again = pre.for_frame(w, h).unwrap();
        assert!(allocations() > before);
        assert!(out.iter().all(|v| v.is_finite()));
    }
}
