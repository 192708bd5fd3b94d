//! The shipped station files load and validate (`Station::load`) with dummy service binaries,
//! so this runs on a machine without the hardware and without a build of the services.

use station_config::{
    ArmBackendKind, CameraSource, ExecutorStartMode, HandBackendKind, PixelFormat, RestartPolicy,
    Scene, Station,
};
use std::path::{Path, PathBuf};

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

/// A temporary directory holding executable dummies of every service binary.
struct Bins(PathBuf);

impl Bins {
    fn new(tag: &str) -> Bins {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("control-bench-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for name in [
            "sim", "arm", "hand", "camera", "policy", "executor", "recorder", "viewer", "teleop",
        ] {
            let p = dir.join(name);
            std::fs::write(&p, "#!/bin/sh\n").unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
        }
        Bins(dir)
    }

    fn load(&self, file: &str) -> Station {
        Station::load(&configs().join(file), std::slice::from_ref(&self.0))
            .unwrap_or_else(|e| panic!("{e}"))
    }
}

impl Drop for Bins {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn simulated_station_validates() {
    let bins = Bins::new("sim");
    let st = bins.load("station.toml");
    assert_eq!(st.name, "sim-station");
    assert!(!st.rt_required, "CI machines cannot have SCHED_FIFO");
    let sim = st.service("sim").expect("sim");
    assert_eq!(sim.binary, bins.0.join("sim"));
    assert!(sim.args.is_empty(), "a sim reads [service.sim], not args");
    assert_eq!(st.scene, Some(Scene::Bread));
    let recorder = st.service("recorder").expect("recorder");
    let dir = &recorder.recorder.as_ref().expect("its table").dir;
    assert!(
        dir.is_absolute() && dir.ends_with("recordings"),
        "{}",
        dir.display()
    );
    assert_eq!(
        sim.sim.as_ref().map(|s| (s.seed, s.lockstep)),
        Some((0, false))
    );
    assert!(sim.critical);
    assert_eq!(sim.restart.policy, RestartPolicy::Never);
    let arm = st.service("arm").expect("arm");
    assert_eq!(
        arm.arm.as_ref().map(|a| a.backend),
        Some(ArmBackendKind::Sim)
    );
    assert_eq!(arm.depends_on, ["sim"]);
    assert!(!arm.critical);
    // The policy is live from the start on the committed tiny checkpoint.
    let policy = st.service("policy").expect("policy");
    let checkpoint = &policy.policy.as_ref().expect("[service.policy]").checkpoint;
    assert!(
        checkpoint.join("model.safetensors").is_file(),
        "{}",
        checkpoint.display()
    );
    let executor = st.service("executor").expect("executor");
    assert_eq!(
        executor.executor.as_ref().map(|e| e.start_mode),
        Some(ExecutorStartMode::Policy)
    );
    assert_eq!(arm.restart.policy, RestartPolicy::Always);
    if let Some(hand) = st.service("hand") {
        assert_eq!(
            hand.hand.as_ref().map(|h| h.backend),
            Some(HandBackendKind::Sim)
        );
        assert_eq!(hand.depends_on, ["sim"]);
    }
    // The sim starts before the arm.
    let pos = |n: &str| {
        st.start_order
            .iter()
            .position(|&i| st.services[i].name == n)
            .unwrap()
    };
    assert!(pos("sim") < pos("arm"));
    let cams: Vec<_> = st
        .cameras()
        .map(|(_, c)| (c.name.as_str(), c.source))
        .collect();
    assert_eq!(
        cams,
        [
            ("wrist_top", CameraSource::Sim),
            ("wrist_bottom", CameraSource::Sim),
            ("overhead", CameraSource::Sim)
        ]
    );
}

#[test]
fn franka_station_validates() {
    let bins = Bins::new("franka");
    let st = bins.load("station.franka.toml");
    assert_eq!(st.name, "franka-station");
    assert!(
        st.rt_required,
        "the robot PC runs no 1 kHz loop without SCHED_FIFO"
    );
    assert!(st.service("sim").is_none(), "the robot PC runs no sim");
    let arm = st.service("arm").expect("arm");
    let table = arm.arm.as_ref().expect("[service.arm]");
    assert_eq!(table.backend, ArmBackendKind::Franka);
    assert_eq!(table.robot_ip, Some("172.16.0.2".parse().unwrap()));
    assert_eq!(arm.rt_priority, 80);
    assert!(!arm.cpu_affinity.is_empty());
    assert!(arm.depends_on.is_empty());
    // Bringing the robot back under torque control is an operator's decision.
    assert_eq!(arm.restart.policy, station_config::RestartPolicy::Never);
    assert_eq!(
        table.franka.error_recovery,
        station_config::ErrorRecovery::Manual
    );
    assert_eq!(table.franka.fci_port, 1337);
    // The file spells out the defaults, so they can be edited in place.
    assert_eq!(
        table.franka.collision,
        station_config::CollisionThresholds::FRANKA_ROS
    );
    assert_eq!(table.load, station_config::HAND_PAYLOAD);
    let hand = st.service("hand").expect("hand");
    assert_eq!(
        hand.hand.as_ref().map(|h| h.backend),
        Some(HandBackendKind::Tendon)
    );
    let bus = hand
        .hand
        .as_ref()
        .and_then(|h| h.tendon.clone())
        .expect("the hand's servo bus");
    assert!(bus.hand_file.is_file(), "{}", bus.hand_file.display());
    let cams: Vec<_> = st.cameras().collect();
    assert_eq!(cams.len(), 3);
    let mut devices = Vec::new();
    for (s, c) in cams {
        assert_eq!(c.source, CameraSource::V4l2, "{}", s.name);
        assert_eq!(
            (c.width, c.height, c.rate_hz, c.pixel_format),
            (640, 480, 30.0, PixelFormat::Rgb8)
        );
        devices.push(c.device.clone().expect("a v4l2 camera has a device"));
    }
    devices.sort();
    devices.dedup();
    assert_eq!(devices.len(), 3, "each camera its own device");
}

/// The robot-PC file runs against fakes through an overlay, without an edit: the arm at the
/// fake robot's address, a camera synthetic (its V4L2 `device` gone with the table it replaces).
/// A mistake in the overlay is named with the overlay's file and field.
#[test]
fn an_overlay_replaces_what_it_gives_of_the_robot_pc_file() {
    let bins = Bins::new("overlay");
    let dir = bins.0.clone();
    let overlay = dir.join("fakes.toml");
    std::fs::write(
        &overlay,
        "[station]\nready_timeout_ms = 30000\n\n\
         [[service]]\nname = \"arm\"\n[service.arm]\nbackend = \"franka\"\nrobot_ip = \"127.0.0.1\"\n\n\
         [[service]]\nname = \"camera_overhead\"\n[service.camera]\nname = \"overhead\"\n\
         source = \"synthetic\"\nwidth = 320\nheight = 240\nrate_hz = 30\npixel_format = \"rgb8\"\n",
    )
    .unwrap();
    let file = configs().join("station.franka.toml");
    let st = Station::load_with_overlay(&file, Some(&overlay), std::slice::from_ref(&dir))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(st.overlay.as_deref(), Some(overlay.as_path()));
    assert_eq!(st.ready_timeout, std::time::Duration::from_secs(30));
    assert!(st.rt_required, "what the overlay does not give stays");
    let arm = st.service("arm").and_then(|s| s.arm.as_ref()).unwrap();
    assert_eq!(arm.robot_ip, Some("127.0.0.1".parse().unwrap()));
    let (_, cam) = st
        .cameras()
        .find(|(s, _)| s.name == "camera_overhead")
        .unwrap();
    assert_eq!(
        (cam.source, cam.device.as_ref(), cam.width),
        (CameraSource::Synthetic, None, 320)
    );
    let (_, top) = st
        .cameras()
        .find(|(s, _)| s.name == "camera_wrist_top")
        .unwrap();
    assert_eq!(top.source, CameraSource::V4l2);

    std::fs::write(&overlay, "[[service]]\nname = \"arm\"\n[service.arm]\nbackend = \"franka\"\nrobot_ip = \"nowhere\"\n").unwrap();
    let e =
        Station::load_with_overlay(&file, Some(&overlay), std::slice::from_ref(&dir)).unwrap_err();
    assert_eq!(e.field, "service[0].arm.robot_ip", "{e}");
    assert!(e.to_string().contains("fakes.toml"), "{e}");
    std::fs::write(
        &overlay,
        "[[service]]\nname = \"gripper\"\nbinary = \"x\"\n",
    )
    .unwrap();
    let e =
        Station::load_with_overlay(&file, Some(&overlay), std::slice::from_ref(&dir)).unwrap_err();
    assert_eq!(
        (e.file.as_path(), e.field.as_str()),
        (overlay.as_path(), "service[0].name"),
        "{e}"
    );
}
