//! Preprocessing a frame with a prepared FramePreprocessor allocates nothing.

use policy_model::preprocess::ImagePreprocess;
use station_msgs::PixelFormat;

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
        let run = allocation_counter::measure(|| {
            p.run(&frame, w, h, stride, format, &mut out).unwrap();
        });
        assert_eq!(run.count_total, 0, "{w}x{h} {format:?}");
        // The counter does see allocations (the test could fail).
        let prepare = allocation_counter::measure(|| {
            let _again = pre.for_frame(w, h).unwrap();
        });
        assert!(prepare.count_total > 0);
        assert!(out.iter().all(|v| v.is_finite()));
    }
}
