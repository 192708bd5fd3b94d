//! Source "sim", in process: load a scene, pose it from a `SimWorldState`, render each of the
//! three cameras (MuJoCo offscreen on EGL; Mesa llvmpipe here) and check what comes out.

use camera::FrameFormat;
use camera::sim_source::SimRenderer;
use sim_scene::{Scene, SceneInstance, WorldConfig};
use station_msgs::{PixelFormat, SimWorldState};

const CAMERAS: [&str; 3] = ["wrist_top", "wrist_bottom", "overhead"];

/// The world state the sim would publish for `scene` at `seed`, with arm joint `j` moved by `dq`.
fn state(scene: Scene, seed: u64, moved: Option<(usize, f64)>) -> SimWorldState {
    let mut world = SceneInstance::new(WorldConfig { scene, seed }).unwrap();
    if let Some((j, dq)) = moved {
        let jid = world
            .model()
            .name_to_id(
                mujoco_rs::prelude::MjtObjBase::mjOBJ_JOINT,
                sim_scene::model::ARM_JOINT_NAMES[j],
            )
            .unwrap();
        let adr = world.model().jnt_qposadr()[jid] as usize;
        world.data_mut().qpos_mut()[adr] += dq;
    }
    let mut s = SimWorldState::default();
    world.world_state(0, &mut s);
    s.stamp_ns = 1;
    s
}

/// Per-channel variance and the number of distinct colours of an RGB frame.
fn stats(frame: &[u8]) -> (f64, usize) {
    let n = frame.len() as f64;
    let mean = frame.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = frame
        .iter()
        .map(|&v| (v as f64 - mean).powi(2))
        .sum::<f64>()
        / n;
    let colours: std::collections::HashSet<&[u8]> = frame.chunks_exact(3).collect();
    (var, colours.len())
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| (x as f64 - y as f64).abs())
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn every_camera_renders_a_real_picture_and_the_wrist_moves_with_the_arm() {
    let format = FrameFormat::packed(224, 224, PixelFormat::Rgb8);
    let still = state(Scene::Bread, 3, None);
    let moved = state(Scene::Bread, 3, Some((0, 0.4)));
    let dump = std::env::var_os("SIM_CAMERA_DUMP");
    for name in CAMERAS {
        let mut r = SimRenderer::new(name, Scene::Bread, format).unwrap();
        let mut a = vec![0u8; format.frame_bytes()];
        let mut b = vec![0u8; format.frame_bytes()];
        r.render(&still, &mut a).unwrap();
        r.render(&moved, &mut b).unwrap();
        let (var, colours) = stats(&a);
        assert!(
            var > 100.0 && colours > 50,
            "{name}: blank-looking frame (variance {var:.1}, {colours} colours)"
        );
        let diff = mean_abs_diff(&a, &b);
        if let Some(dir) = &dump {
            for (tag, img) in [("still", &a), ("moved", &b)] {
                let p = std::path::Path::new(dir).join(format!("{name}_{tag}.ppm"));
                let mut f = b"P6\n224 224\n255\n".to_vec();
                f.extend_from_slice(img);
                std::fs::write(p, f).unwrap();
            }
        }
        eprintln!("{name}: variance {var:.0}, {colours} colours, moved-arm diff {diff:.1}");
        if name.starts_with("wrist") {
            // Joint 1 turned by 0.4 rad: the wrist cameras look elsewhere.
            assert!(
                diff > 5.0,
                "{name}: moving the arm barely changed the image ({diff:.2})"
            );
        }
        // Rendering the same state twice gives the same picture.
        let mut c = vec![0u8; format.frame_bytes()];
        r.render(&still, &mut c).unwrap();
        assert_eq!(a, c, "{name}: rendering is not repeatable");
    }
}

/// The first seed (of 200) whose task config has the table colour `name`.
fn seed_with_table(name: &str) -> u64 {
    (0..200)
        .find(|&s| {
            sim_scene::model::build(Scene::Bread, s)
                .unwrap()
                .1
                .table
                .name
                == name
        })
        .unwrap_or_else(|| panic!("no {name} table among 200 seeds"))
}

fn mean(frame: &[u8]) -> f64 {
    frame.iter().map(|&v| v as f64).sum::<f64>() / frame.len() as f64
}

#[test]
fn the_task_config_shows_in_the_overhead_frame_and_a_seed_renders_alike() {
    let format = FrameFormat::packed(160, 120, PixelFormat::Rgb8);
    let (dark, light) = (seed_with_table("charcoal"), seed_with_table("oak"));
    let (dark_state, light_state) = (
        state(Scene::Bread, dark, None),
        state(Scene::Bread, light, None),
    );
    // One renderer through both seeds (as a camera sees episodes change), and a fresh one.
    let mut r = SimRenderer::new("overhead", Scene::Bread, format).unwrap();
    let frame = |r: &mut SimRenderer, s: &SimWorldState| {
        let mut out = vec![0u8; format.frame_bytes()];
        r.render(s, &mut out).unwrap();
        out
    };
    let a = frame(&mut r, &dark_state);
    assert_eq!(r.world().config().seed, dark);
    assert_eq!(
        r.world().task_config(),
        SceneInstance::new(WorldConfig {
            scene: Scene::Bread,
            seed: dark
        })
        .unwrap()
        .task_config()
    );
    let b = frame(&mut r, &light_state);
    let a_again = frame(&mut r, &dark_state);
    let mut fresh = SimRenderer::new("overhead", Scene::Bread, format).unwrap();
    let a_fresh = frame(&mut fresh, &dark_state);
    let diff = mean_abs_diff(&a, &b);
    eprintln!(
        "overhead: seed {dark} (charcoal table) mean {:.1}, seed {light} (oak table) mean {:.1}, mean abs diff {diff:.1}",
        mean(&a),
        mean(&b)
    );
    assert!(diff > 20.0, "table colours barely show ({diff:.1})");
    assert!(
        mean(&b) > mean(&a) + 20.0,
        "the oak table should look lighter"
    );
    assert_eq!(
        a, a_again,
        "the same seed renders the same frame after another seed"
    );
    assert_eq!(
        a, a_fresh,
        "the same seed renders the same frame in another renderer"
    );
}

#[test]
fn rows_come_out_top_down_and_formats_agree() {
    // The overhead camera's image up is away from the robot (+x): the robot base (and the arm)
    // is in the bottom half, only table in the top rows. Compare gray and bgr against rgb.
    let rgb_f = FrameFormat::packed(160, 120, PixelFormat::Rgb8);
    let st = state(Scene::Table, 0, None);
    let mut rgb = vec![0u8; rgb_f.frame_bytes()];
    SimRenderer::new("overhead", Scene::Table, rgb_f)
        .unwrap()
        .render(&st, &mut rgb)
        .unwrap();
    let bgr_f = FrameFormat::packed(160, 120, PixelFormat::Bgr8);
    let mut bgr = vec![0u8; bgr_f.frame_bytes()];
    SimRenderer::new("overhead", Scene::Table, bgr_f)
        .unwrap()
        .render(&st, &mut bgr)
        .unwrap();
    for (p, q) in rgb.chunks_exact(3).zip(bgr.chunks_exact(3)) {
        assert_eq!([p[2], p[1], p[0]], [q[0], q[1], q[2]]);
    }
    let gray_f = FrameFormat::packed(160, 120, PixelFormat::Gray8);
    let mut gray = vec![0u8; gray_f.frame_bytes()];
    SimRenderer::new("overhead", Scene::Table, gray_f)
        .unwrap()
        .render(&st, &mut gray)
        .unwrap();
    let (var, _) = stats(&rgb);
    assert!(var > 50.0, "overhead frame looks blank");
    assert!(gray.iter().collect::<std::collections::HashSet<_>>().len() > 10);
    // The light arm (rgba 0.92) against the brown table: the brightest rows are in the bottom
    // half (near the robot base at the image bottom), proving the flip.
    let row_brightness = |y: usize| {
        gray[y * 160..(y + 1) * 160]
            .iter()
            .map(|&v| v as u64)
            .sum::<u64>()
    };
    let top: u64 = (0..30).map(row_brightness).sum();
    let bottom: u64 = (90..120).map(row_brightness).sum();
    assert!(
        bottom > top,
        "the arm should be at the bottom of the overhead image (top {top}, bottom {bottom})"
    );
}

#[test]
fn clear_errors_for_a_wrong_camera_scene_or_size() {
    let f = FrameFormat::packed(64, 48, PixelFormat::Rgb8);
    let e = SimRenderer::new("side", Scene::Arm, f)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("camera side") && e.contains("no MuJoCo camera named \"side\""),
        "{e}"
    );
    let big = FrameFormat::packed(4000, 3000, PixelFormat::Rgb8);
    let e = SimRenderer::new("overhead", Scene::Arm, big)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("larger than the model's offscreen buffer"),
        "{e}"
    );
    let mut r = SimRenderer::new("overhead", Scene::Arm, f).unwrap();
    let mut out = vec![0u8; f.frame_bytes()];
    let e = r
        .render(&state(Scene::Bread, 0, None), &mut out)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("overhead") && e.contains("\"bread\"") && e.contains("\"arm\""),
        "{e}"
    );
    // The arm-only model has the wrist cameras too.
    SimRenderer::new("wrist_top", Scene::Arm, f)
        .unwrap()
        .render(&state(Scene::Arm, 0, None), &mut out)
        .unwrap();
}

#[test]
fn rendering_a_moving_world_allocates_nothing_after_the_first_frame() {
    let format = FrameFormat::packed(224, 224, PixelFormat::Rgb8);
    let mut r = SimRenderer::new("overhead", Scene::Bread, format).unwrap();
    let states: Vec<SimWorldState> = (0..20)
        .map(|k| state(Scene::Bread, 0, Some((k % 7, 0.02 * k as f64))))
        .collect();
    let mut out = vec![0u8; format.frame_bytes()];
    // The first frame sets up the renderer's scene and GL buffers.
    r.render(&states[0], &mut out).unwrap();
    let counted = allocation_counter::measure(|| {
        for s in &states[1..] {
            r.render(s, &mut out).unwrap();
        }
    });
    assert_eq!(
        counted.count_total, 0,
        "{counted:?} in 19 frames (this thread; Mesa's own threads are not counted)"
    );
}
