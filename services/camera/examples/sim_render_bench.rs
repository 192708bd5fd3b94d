//! `cargo run -p camera --example sim_render_bench [frames]`: milliseconds per rendered frame of
//! source "sim" (pose from a world state + MuJoCo offscreen render on EGL + copy into the frame),
//! for each camera at 224x224 and 640x480, scene bread. With LP_NUM_THREADS=N in the environment
//! Mesa's llvmpipe uses N render threads (default: one per core).

use camera::FrameFormat;
use camera::sim_source::SimRenderer;
use sim_scene::{Scene, SceneInstance, WorldConfig};
use station_msgs::{PixelFormat, SimWorldState, monotonic_ns};

fn main() {
    let frames: usize = std::env::args()
        .nth(1)
        .map_or(100, |a| a.parse().expect("frames"));
    let mut world = SceneInstance::new(WorldConfig {
        scene: Scene::Bread,
        seed: 0,
    })
    .unwrap();
    let mut state = SimWorldState::default();
    println!("camera        size      ms/frame (mean)  p90   max   ({frames} frames)");
    for (w, h) in [(224, 224), (640, 480)] {
        for name in ["wrist_top", "wrist_bottom", "overhead"] {
            let format = FrameFormat::packed(w, h, PixelFormat::Rgb8);
            let mut r = SimRenderer::new(name, Scene::Bread, format).unwrap();
            let mut out = vec![0u8; format.frame_bytes()];
            let mut times = Vec::with_capacity(frames);
            for i in 0..frames {
                // Move joint 1 a little each frame, as a running arm would.
                world.data_mut().qpos_mut()[0] = 0.3 * (i as f64 * 0.05).sin();
                world.world_state(0, &mut state);
                let t0 = monotonic_ns();
                r.render(&state, &mut out).unwrap();
                times.push((monotonic_ns() - t0) as f64 / 1e6);
            }
            let mean = times.iter().sum::<f64>() / frames as f64;
            times.sort_by(f64::total_cmp);
            let p90 = times[frames * 9 / 10];
            println!(
                "{name:<13} {w}x{h:<6} {mean:>8.2}        {p90:>6.2} {:>6.2}",
                times[frames - 1]
            );
        }
    }
}
