//! Roles, role tables and the data-flow graph of a station file.

use station_config::{ArmBackendKind, ConfigError, ExecutorStartMode, Graph, Role, Scene, Station};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

/// A temp dir with dummy executables named after the roles and an empty `iceoryx2.toml`.
struct Fixture(PathBuf);

impl Fixture {
    fn new() -> Fixture {
        use std::os::unix::fs::PermissionsExt;
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "station-config-roles-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("bin")).unwrap();
        for name in [
            "sim", "arm", "hand", "executor", "camera", "recorder", "teleop", "stand-in",
        ] {
            let p = dir.join("bin").join(name);
            std::fs::write(&p, "#!/bin/sh\n").unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
        }
        std::fs::write(dir.join("iceoryx2.toml"), "").unwrap();
        Fixture(dir)
    }

    fn load(&self, body: &str) -> Result<Station, ConfigError> {
        let path = self.0.join("station.toml");
        let text = format!(
            "[station]\nname = \"t\"\niceoryx2_config = \"iceoryx2.toml\"\nscene = \"bread\"\n{body}"
        );
        std::fs::write(&path, text).unwrap();
        Station::load(&path, &[self.0.join("bin")])
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

const ROBOT: &str = "
[[service]]
name = \"sim\"
binary = \"sim\"
[[service]]
name = \"arm\"
binary = \"arm\"
[[service]]
name = \"hand\"
binary = \"hand\"
";

#[test]
fn roles_come_from_the_binary_or_the_table_and_tables_get_defaults() {
    let f = Fixture::new();
    let st = f
        .load(&format!(
            "{ROBOT}[[service]]\nname = \"exe\"\nbinary = \"executor\"\n\
             [[service]]\nname = \"x\"\nbinary = \"stand-in\"\nargs = [\"--fast\"]\n"
        ))
        .unwrap();
    let roles: Vec<Role> = st.services.iter().map(|s| s.role).collect();
    assert_eq!(
        roles,
        [
            Role::Sim,
            Role::Arm,
            Role::Hand,
            Role::Executor,
            Role::External
        ]
    );
    assert_eq!(st.scene, Some(Scene::Bread));
    let arm = st.service("arm").unwrap().arm.clone().unwrap();
    assert_eq!(arm.backend, ArmBackendKind::Sim);
    let exe = st.service("exe").unwrap().executor.clone().unwrap();
    assert_eq!(exe.start_mode, ExecutorStartMode::Hold);
    assert_eq!(st.service("x").unwrap().args, ["--fast"]);
    assert!(st.service("sim").unwrap().arm.is_none());
}

#[test]
fn a_table_of_another_role_is_refused_at_its_line() {
    let f = Fixture::new();
    let e = f
        .load(&format!("{ROBOT}[service.sim]\nseed = 1\n"))
        .unwrap_err();
    assert_eq!(e.field, "service[2].sim");
    assert!(e.message.contains("this service's role is `hand`"), "{e}");
    assert_eq!(e.line, 15, "{e}");
}

#[test]
fn a_franka_arm_needs_its_address_and_a_sim_arm_has_none() {
    let f = Fixture::new();
    let e = f
        .load(
            &format!("{ROBOT}[service.arm]\nbackend = \"franka\"\n")
                .replace("[[service]]\nname = \"hand\"\nbinary = \"hand\"\n", ""),
        )
        .unwrap_err();
    assert_eq!(e.field, "service[1].arm.robot_ip", "{e}");
    let e = f
        .load(&format!(
            "[[service]]\nname = \"arm\"\nbinary = \"arm\"\n[service.arm]\nrobot_ip = \"10.0.0.2\"\n{ROBOT}"
        ))
        .unwrap_err();
    assert_eq!(e.field, "service[0].arm.robot_ip", "{e}");
}

#[test]
fn a_tendon_hand_needs_its_bus_and_a_sim_hand_has_none() {
    let f = Fixture::new();
    let tendon = |fields: &str| {
        f.load(&format!(
            "{ROBOT}[service.hand]\nbackend = \"tendon\"\n{fields}"
        ))
    };
    let e = tendon("hand_file = \"hand.toml\"\n").unwrap_err();
    assert_eq!(e.field, "service[2].hand.port", "{e}");
    assert!(e.message.contains("needs `port = \"/dev/ttyUSB0\""), "{e}");
    let e = tendon("port = \"/dev/ttyUSB0\"\n").unwrap_err();
    assert_eq!(e.field, "service[2].hand.hand_file", "{e}");
    let e = tendon("port = \"/dev/ttyUSB0\"\nhand_file = \"h.toml\"\nbaud_rate = 115201\n")
        .unwrap_err();
    assert_eq!(e.field, "service[2].hand.baud_rate", "{e}");
    assert!(
        e.message.contains("115201 is not a rate the servos take"),
        "{e}"
    );
    let e =
        tendon("port = \"/dev/ttyUSB0\"\nhand_file = \"h.toml\"\nrate_hz = 2000\n").unwrap_err();
    assert_eq!(e.field, "service[2].hand.rate_hz", "{e}");
    let st = tendon("port = \"/dev/ttyUSB0\"\nhand_file = \"hands/h.toml\"\nbaud_rate = 3000000\n")
        .unwrap();
    let bus = st.services[2]
        .hand
        .as_ref()
        .unwrap()
        .tendon
        .clone()
        .unwrap();
    assert_eq!(bus.port, PathBuf::from("/dev/ttyUSB0"));
    assert_eq!(bus.baud_rate, 3_000_000);
    assert_eq!(bus.rate_hz, 200, "the default");
    assert_eq!(
        bus.hand_file,
        f.0.join("hands/h.toml"),
        "relative to the station file"
    );
    let e = f
        .load(&format!("{ROBOT}[service.hand]\nport = \"/dev/ttyUSB0\"\n"))
        .unwrap_err();
    assert_eq!(e.field, "service[2].hand.port", "{e}");
    assert!(e.message.contains("only a \"tendon\" hand"), "{e}");
}

#[test]
fn a_station_with_a_sim_needs_a_scene_and_the_arm_scene_has_no_hand() {
    let f = Fixture::new();
    let path = f.0.join("station.toml");
    std::fs::write(
        &path,
        format!("[station]\nname = \"t\"\niceoryx2_config = \"iceoryx2.toml\"\n{ROBOT}"),
    )
    .unwrap();
    let e = Station::load(&path, &[f.0.join("bin")]).unwrap_err();
    assert_eq!(e.field, "station.scene", "{e}");
    std::fs::write(
        &path,
        format!(
            "[station]\nname = \"t\"\niceoryx2_config = \"iceoryx2.toml\"\nscene = \"arm\"\n{ROBOT}"
        ),
    )
    .unwrap();
    let e = Station::load(&path, &[f.0.join("bin")]).unwrap_err();
    assert_eq!((e.field.as_str(), e.line), ("station.scene", 4), "{e}");
    assert!(e.message.contains("has no hand"), "{e}");
}

#[test]
fn the_graph_links_each_reader_to_its_writer() {
    let f = Fixture::new();
    let st = f
        .load(&format!(
            "{ROBOT}[[service]]\nname = \"exe\"\nbinary = \"executor\"\n\
             [[service]]\nname = \"cam\"\nbinary = \"camera\"\n[service.camera]\nname = \"top\"\n\
             source = \"sim\"\nwidth = 8\nheight = 8\nrate_hz = 15\npixel_format = \"rgb8\"\n"
        ))
        .unwrap();
    let g = Graph::of(&st);
    let edge = |from: &str, to: &str, topic: &str| {
        g.edges.iter().any(|e| {
            g.nodes[e.from].name == from && g.nodes[e.to].name == to && e.topic.name() == topic
        })
    };
    assert!(edge("exe", "arm", "arm/target/v1"));
    assert!(edge("exe", "hand", "hand/target/v1"));
    assert!(edge("arm", "sim", "sim/arm/command/v1"));
    assert!(edge("sim", "arm", "sim/arm/state/v1"));
    assert!(edge("sim", "cam", "sim/world/state/v2"));
    assert!(edge("orchestrator", "exe", "executor/control/v1"));
    // One writer a command topic.
    for topic in ["arm/target/v1", "hand/target/v1", "executor/control/v1"] {
        let writers: Vec<&str> = g
            .nodes
            .iter()
            .filter(|n| n.publishes.iter().any(|t| t.name() == topic))
            .map(|n| n.name.as_str())
            .collect();
        assert_eq!(writers.len(), 1, "{topic}: {writers:?}");
    }
    // Nobody reads the camera here: its topic is published and has no edge.
    assert!(
        !g.edges
            .iter()
            .any(|e| e.topic.name() == "camera/top/frame/v1")
    );
    let dot = g.to_dot("t");
    assert!(dot.contains("label=\"arm/target/v1\", style=bold"), "{dot}");
}

#[test]
fn the_arm_table_sets_gains_and_may_only_tighten_limits() {
    let f = Fixture::new();
    let st = f
        .load(&ROBOT.replace(
            "binary = \"arm\"\n",
            "binary = \"arm\"\n[service.arm]\nstiffness_translation_n_per_m = 800.0\n\
             max_torque_step_nm = 0.5\n",
        ))
        .unwrap();
    let arm = st.service("arm").unwrap().arm.clone().unwrap();
    assert_eq!(arm.gains.translational_stiffness, 800.0);
    assert_eq!(arm.limits.max_torque_step_nm, 0.5);
    let limits = station_config::ArmLimits::controller();
    assert_eq!(
        arm.limits.position_error_clip_m,
        limits.position_error_clip_m
    );

    // Loosening a limit is refused at its line, naming the field.
    let e = f
        .load(&ROBOT.replace(
            "binary = \"arm\"\n",
            "binary = \"arm\"\n[service.arm]\nmax_torque_step_nm = 5.0\n",
        ))
        .unwrap_err();
    assert_eq!(e.field, "service[1].arm.max_torque_step_nm", "{e}");
    assert!(e.message.contains("may only tighten"), "{e}");
    assert_eq!(e.line, 13, "{e}");
    // A gain beyond the controller's range, and one that is not finite.
    let e = f
        .load(&ROBOT.replace(
            "binary = \"arm\"\n",
            "binary = \"arm\"\n[service.arm]\nstiffness_rotation_nm_per_rad = 1e6\n",
        ))
        .unwrap_err();
    assert_eq!(
        e.field, "service[1].arm.stiffness_rotation_nm_per_rad",
        "{e}"
    );
    let e = f
        .load(&ROBOT.replace(
            "binary = \"arm\"\n",
            "binary = \"arm\"\n[service.arm]\nposition_error_clip_m = nan\n",
        ))
        .unwrap_err();
    assert_eq!(e.field, "service[1].arm.position_error_clip_m", "{e}");
}

#[test]
fn the_recorder_table_is_checked_and_its_folder_is_beside_the_station_file() {
    let f = Fixture::new();
    let st = f
        .load(&format!(
            "{ROBOT}[[service]]\nname = \"rec\"\nbinary = \"recorder\"\n\
             [service.recorder]\ndir = \"eps\"\ncompression = \"lz4\"\nflush_ms = 250\n"
        ))
        .unwrap();
    let rec = st.service("rec").unwrap();
    assert_eq!(rec.role, Role::Recorder);
    let table = rec.recorder.clone().unwrap();
    assert_eq!(table.dir, f.0.join("eps"));
    assert_eq!(table.compression, station_config::RecorderCompression::Lz4);
    assert_eq!(table.flush.as_millis(), 250);
    // Without a table: defaults, beside the station file.
    let st = f
        .load(&format!(
            "{ROBOT}[[service]]\nname = \"rec\"\nbinary = \"recorder\"\n"
        ))
        .unwrap();
    assert_eq!(
        st.service("rec").unwrap().recorder.clone().unwrap().dir,
        f.0.join("recordings")
    );
    // A flush interval over 1 s would lose more than a second in a crash.
    let e = f
        .load(&format!(
            "{ROBOT}[[service]]\nname = \"rec\"\nbinary = \"recorder\"\n\
             [service.recorder]\nflush_ms = 5000\n"
        ))
        .unwrap_err();
    assert_eq!(e.field, "service[3].recorder.flush_ms", "{e}");
    let e = f
        .load(&format!(
            "{ROBOT}[[service]]\nname = \"rec\"\nbinary = \"recorder\"\n\
             [service.recorder]\ncompression = \"gzip\"\n"
        ))
        .unwrap_err();
    assert!(e.field.starts_with("service[3]"), "{e}");
    // JPEG only for cameras the station has.
    let e = f
        .load(&format!(
            "{ROBOT}[[service]]\nname = \"rec\"\nbinary = \"recorder\"\n\
             [service.recorder]\njpeg_cameras = [\"nowhere\"]\n"
        ))
        .unwrap_err();
    assert_eq!(e.field, "service[3].recorder.jpeg_cameras", "{e}");
    assert!(e.message.contains("no camera `nowhere`"), "{e}");
}

#[test]
fn the_teleop_table_names_its_devices_and_refuses_what_it_cannot_drive() {
    use station_config::{ClutchMode, FingerInput, GloveListen, WristInput};
    let f = Fixture::new();
    let teleop = |table: &str| {
        f.load(&format!(
            "{ROBOT}[[service]]\nname = \"teleop\"\nbinary = \"teleop\"\n[service.teleop]\n{table}"
        ))
    };
    // Defaults: a SpaceMouse on the wrist, the clutch toggled by button 0, episodes by button 1.
    let st = teleop("").unwrap();
    let t = st.service("teleop").unwrap();
    assert_eq!(t.role, Role::Teleop);
    let spec = t.teleop.clone().unwrap();
    assert_eq!(
        (spec.wrist, spec.fingers, spec.clutch),
        (
            WristInput::Spacemouse,
            FingerInput::None,
            ClutchMode::Toggle
        )
    );
    assert_eq!(
        (spec.clutch_button, spec.episode_button, spec.rate_hz),
        (Some(0), Some(1), 60.0)
    );

    let st = teleop(
        "clutch = \"hold\"\nepisode_button = -1\n[service.teleop.spacemouse]\naxes = [\"-y\", \"x\", \"z\"]\nlinear_m_s = 0.2\n\
         [service.teleop.glove]\nlisten = \"udp://0.0.0.0:7400\"\n",
    )
    .unwrap();
    let spec = st.service("teleop").unwrap().teleop.clone().unwrap();
    assert_eq!(spec.spacemouse.axes, [(1, -1.0), (0, 1.0), (2, 1.0)]);
    assert_eq!(
        (spec.episode_button, spec.spacemouse.linear_m_s),
        (None, 0.2)
    );
    assert_eq!(
        spec.glove.listen,
        GloveListen::Udp("0.0.0.0:7400".parse().unwrap())
    );

    for (table, field, says) in [
        ("rate_hz = 10\n", "service[3].teleop.rate_hz", ">= 30"),
        (
            "wrist = \"scripted\"\n",
            "service[3].teleop.scripted.file",
            "needs",
        ),
        (
            "fingers = \"glove\"\n",
            "service[3].teleop.retarget",
            "need",
        ),
        (
            "retarget = \"nope.yml\"\n",
            "service[3].teleop.retarget",
            "no such file",
        ),
        (
            "max_linear_m_s = 2.0\n",
            "service[3].teleop.max_linear_m_s",
            "at most 1",
        ),
        (
            "[service.teleop.spacemouse]\naxes = [\"x\", \"x\", \"z\"]\n",
            "service[3].teleop.spacemouse.axes",
            "once",
        ),
        (
            "[service.teleop.spacemouse]\nlinear_m_s = 0.5\n",
            "service[3].teleop.spacemouse.linear_m_s",
            "max_linear_m_s",
        ),
        (
            "[service.teleop.glove]\nlisten = \"tcp://x\"\n",
            "service[3].teleop.glove.listen",
            "udp://",
        ),
        ("task = \"", "service[3].teleop.task", "64 bytes"),
    ] {
        let table = if table == "task = \"" {
            format!("task = \"{}\"\n", "t".repeat(65))
        } else {
            table.to_string()
        };
        let e = teleop(&table).unwrap_err();
        assert_eq!(e.field, field, "{table}: {e}");
        assert!(e.message.contains(says), "{table}: {e}");
    }
}

#[test]
fn a_staged_failure_is_named_by_its_label_and_a_bad_one_lists_them() {
    let f = Fixture::new();
    // The sim is the first service: its table goes right after it.
    let with_sim = |table: &str| {
        ROBOT.replacen(
            "binary = \"sim\"\n",
            &format!("binary = \"sim\"\n{table}"),
            1,
        )
    };
    let st = f
        .load(&with_sim("[service.sim]\nseed = 3\nstage = \"no_grasp\"\n"))
        .unwrap();
    let sim = st.service("sim").unwrap().sim.clone().unwrap();
    assert_eq!(sim.stage, station_msgs::StagedFailure::NoGrasp);
    let e = f
        .load(&with_sim("[service.sim]\nstage = \"dropped\"\n"))
        .unwrap_err();
    assert_eq!(e.field, "service[0].sim.stage", "{e}");
    assert!(
        e.message.contains("\"dropped\"")
            && e.message
                .contains("none, unstable_grasp, no_grasp, misalignment"),
        "{e}"
    );
    let st = f.load(ROBOT).unwrap();
    assert_eq!(
        st.service("sim").unwrap().sim.clone().unwrap().stage,
        station_msgs::StagedFailure::None
    );
}
