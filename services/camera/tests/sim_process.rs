//! The real `sim` and a real `camera` with `source = "sim"` on a private station file: the sim
//! publishes `sim/world/state/v2`, the camera renders the wrist camera from it and publishes
//! frames at its configured rate, with increasing exposure times that are the world states'
//! stamps (in the past, never after the frame was published).
//!
//! The `sim` binary is the one cargo built next to this test (`cargo test -p camera -p sim`, or
//! any workspace build); this crate uses the sim only as a library, so cargo does not build it
//! for `cargo test -p camera` alone.

use station_ipc::Ipc;
use station_ipc::resources::ScratchDomain;
use station_msgs::{PixelFormat, camera_frame, sim_world_state};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const RATE_HZ: f64 = 15.0;

fn sim_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().and_then(Path::parent).unwrap().join("sim");
    assert!(
        path.exists(),
        "{} is missing: build it with the camera tests (cargo test -p camera -p sim) or cargo build -p sim",
        path.display()
    );
    path
}

fn station_file(domain: &ScratchDomain) -> PathBuf {
    let s = &domain.settings;
    std::fs::create_dir_all(&s.root).unwrap();
    let path = s.root.join("station.toml");
    std::fs::write(
        &path,
        format!(
            "[station]\nname = \"simcam\"\niceoryx2_config = {:?}\nipc_prefix = {:?}\nipc_root = {:?}\nscene = \"table\"\n\n\
             [[service]]\nname = \"sim\"\nbinary = {:?}\n[service.sim]\nseed = 2\n\n\
             [[service]]\nname = \"camera_wrist_top\"\nbinary = {:?}\n\
             [service.camera]\nname = \"wrist_top\"\nsource = \"sim\"\nwidth = 224\nheight = 224\n\
             rate_hz = {RATE_HZ}\npixel_format = \"bgr8\"\nmax_readers = 2\n",
            s.config_file.canonicalize().unwrap(),
            s.prefix,
            s.root,
            sim_binary(),
            env!("CARGO_BIN_EXE_camera"),
        ),
    )
    .unwrap();
    path
}

/// Kills the child if the test fails before it ends.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn spawn(binary: &Path, station: &Path, service: &str) -> Guard {
    Guard(
        Command::new(binary)
            .arg("--station")
            .arg(station)
            .args(["--service", service])
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    )
}

fn terminate(child: &mut Guard, what: &str) {
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.0.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let status = child.0.wait().unwrap();
    assert!(status.success(), "{what} exited with {status}");
}

#[test]
fn a_sim_camera_process_renders_the_running_sim_at_its_rate() {
    let domain = ScratchDomain::new("simcam");
    let station = station_file(&domain);
    let ipc = Ipc::new("test_reader", &domain.settings).unwrap();
    let frames = ipc.slice_subscriber(&camera_frame("wrist_top", 2)).unwrap();
    let states = ipc.subscriber(&sim_world_state()).unwrap();
    let mut sim = spawn(&sim_binary(), &station, "sim");
    let mut cam = spawn(
        Path::new(env!("CARGO_BIN_EXE_camera")),
        &station,
        "camera_wrist_top",
    );

    // The first frame (model load, EGL context, first state).
    let deadline = Instant::now() + Duration::from_secs(20);
    while frames.receive().unwrap().is_none() {
        assert!(
            Instant::now() < deadline,
            "the sim camera never published a frame"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    // The world state the camera renders from: 100 Hz, scene and seed of the sim.
    let s = *states
        .receive()
        .unwrap()
        .expect("sim/world/state/v2 flows")
        .payload();
    assert_eq!((s.scene.as_str(), s.seed), ("table", 2));
    assert!(s.nq as usize >= 27 && s.qpos()[..7].iter().all(|q| q.is_finite()));

    // Two seconds of frames.
    let window = Duration::from_secs(2);
    let start = Instant::now();
    let (mut count, mut last_exposure, mut last_seq) = (0u64, 0u64, None);
    while start.elapsed() < window {
        while let Some(f) = frames.receive().unwrap() {
            let h = *f.user_header();
            assert_eq!((h.width, h.height, h.stride), (224, 224, 224 * 3));
            assert_eq!(h.pixel_format, PixelFormat::Bgr8.code());
            assert!(
                h.exposure_ns > last_exposure,
                "exposure times must increase: {h:?}"
            );
            assert!(
                h.exposure_ns <= h.publish_ns,
                "exposed after it was published: {h:?}"
            );
            // The picture is at most a state period plus a render old when it goes out.
            let age_ms = (h.publish_ns - h.exposure_ns) as f64 / 1e6;
            assert!(
                age_ms < 100.0,
                "frame {} was {age_ms:.1} ms old when published",
                h.seq
            );
            if let Some(prev) = last_seq {
                assert!(h.seq > prev);
            }
            let px = f.payload();
            let mean = px.iter().map(|&v| v as f64).sum::<f64>() / px.len() as f64;
            let var = px.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / px.len() as f64;
            assert!(
                var > 100.0,
                "frame {} looks blank (variance {var:.1})",
                h.seq
            );
            last_exposure = h.exposure_ns;
            last_seq = Some(h.seq);
            count += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let rate = count as f64 / window.as_secs_f64();
    eprintln!("sim camera: {count} frames in {window:?} = {rate:.1} Hz (configured {RATE_HZ})");
    assert!(
        (RATE_HZ * 0.75..=RATE_HZ * 1.1).contains(&rate),
        "{rate:.1} Hz, configured {RATE_HZ}"
    );

    terminate(&mut cam, "camera");
    terminate(&mut sim, "sim");
}
