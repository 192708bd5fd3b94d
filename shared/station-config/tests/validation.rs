//! Station files, good and bad, checked against the exact line and field of the error.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use station_config::{CameraSource, ConfigError, PixelFormat, RestartPolicy, Station};

/// A temp dir holding `bin/camera` (an executable dummy) and an empty `iceoryx2.toml`;
/// removed on drop.
struct Fixture {
    dir: PathBuf,
}

impl Fixture {
    fn new() -> Fixture {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let unique = format!(
            "station-config-test-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        );
        let dir = std::env::temp_dir().join(unique);
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("bin")).unwrap();
        let fixture = Fixture { dir };
        fixture.executable("bin/camera");
        fixture.executable("bin/tool");
        std::fs::write(fixture.dir.join("iceoryx2.toml"), "").unwrap();
        fixture
    }

    fn executable(&self, rel: &str) -> PathBuf {
        use std::os::unix::fs::PermissionsExt;
        let p = self.dir.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, "#!/bin/sh\n").unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
        p
    }

    fn bin_dirs(&self) -> Vec<PathBuf> {
        vec![self.dir.join("bin")]
    }

    fn load(&self, text: &str) -> Result<Station, ConfigError> {
        let path = self.dir.join("station.toml");
        std::fs::write(&path, text).unwrap();
        Station::load(&path, &self.bin_dirs())
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Lines 1-4 are the station table and a blank line, so `body` starts on line 5.
fn station(body: &str) -> String {
    format!("[station]\nname = \"t\"\niceoryx2_config = \"iceoryx2.toml\"\n\n{body}")
}

/// Service `a` (lines 5-7 once under `station`) with a camera (lines 8-14).
const CAM_A: &str = "\
[[service]]
name = \"a\"
binary = \"camera\"
[service.camera]
name = \"cam_a\"
source = \"synthetic\"
width = 640
height = 480
rate_hz = 30
pixel_format = \"rgb8\"
";

/// Service `b` with its camera, to append after `CAM_A` (lines 15-24).
const CAM_B: &str = "\
[[service]]
name = \"b\"
binary = \"camera\"
[service.camera]
name = \"cam_b\"
source = \"synthetic\"
width = 640
height = 480
rate_hz = 30.0
pixel_format = \"gray8\"
";

fn svc(name: &str, extra: &str) -> String {
    format!("[[service]]\nname = \"{name}\"\nbinary = \"tool\"\n{extra}")
}

#[test]
fn malformed_files_name_line_and_field() {
    let v4l2 = CAM_A.replace("\"synthetic\"", "\"v4l2\"");
    let cases: Vec<(&str, String, usize, &str)> = vec![
        (
            "v4l2 camera without a device",
            station(&v4l2),
            9,
            "service[0].camera.device",
        ),
        (
            "device on a synthetic camera",
            station(&format!("{CAM_A}device = \"/dev/video0\"\n")),
            15,
            "service[0].camera.device",
        ),
        (
            "device outside /dev",
            station(&format!("{v4l2}device = \"video0\"\n")),
            15,
            "service[0].camera.device",
        ),
        (
            "syntax: unterminated string",
            "[station]\nname = \"t\n".into(),
            2,
            "name",
        ),
        (
            "syntax: double equals",
            "[station]\nname = \"t\"\niceoryx2_config = = \"x\"\n".into(),
            3,
            "iceoryx2_config",
        ),
        (
            "syntax: bad header",
            station("[[service]\nname = \"a\"\n"),
            5,
            "",
        ),
        (
            "unknown field in station",
            station("colour = 1\n"),
            5,
            "station.colour",
        ),
        (
            "unknown field in service",
            station(&svc("a", "binar = \"x\"\n")),
            8,
            "service[0].binar",
        ),
        (
            "unknown field in 2nd service",
            station(&format!("{}{}", svc("a", ""), svc("b", "crit = true\n"))),
            11,
            "service[1].crit",
        ),
        (
            "unknown field in camera",
            station(&CAM_A.replace("width", "widht")),
            11,
            "service[0].camera.widht",
        ),
        (
            "unknown field in restart",
            station(&svc("a", "restart = { policy = \"never\", tries = 3 }\n")),
            8,
            "service[0].restart.tries",
        ),
        ("unknown table", station("[stations]\n"), 5, "stations"),
        (
            "missing station.name",
            "[station]\niceoryx2_config = \"iceoryx2.toml\"\n".into(),
            1,
            "station.name",
        ),
        (
            "missing service.binary",
            station("[[service]]\nname = \"a\"\n"),
            5,
            "service[0].binary",
        ),
        (
            "missing camera.width",
            station(&CAM_A.replace("width = 640\n", "")),
            8,
            "service[0].camera.width",
        ),
        (
            "binary does not exist",
            station(&CAM_A.replace("\"camera\"", "\"no_such_binary_xyz\"")),
            7,
            "service[0].binary",
        ),
        (
            "binary path does not exist",
            station(&svc("a", "").replace("\"tool\"", "\"bin/nope\"")),
            7,
            "service[0].binary",
        ),
        (
            "binary not executable",
            station(&svc("a", "").replace("\"tool\"", "\"./iceoryx2.toml\"")),
            7,
            "service[0].binary",
        ),
        (
            "bare binary not executable",
            station(&svc("a", "").replace("\"tool\"", "\"plain\"")),
            7,
            "service[0].binary",
        ),
        (
            "two services, one name",
            station(&format!("{}{}", svc("a", ""), svc("a", ""))),
            9,
            "service[1].name",
        ),
        (
            "two cameras, one name",
            station(&format!("{CAM_A}{}", CAM_B.replace("cam_b", "cam_a"))),
            19,
            "service[1].camera.name",
        ),
        (
            "rate_hz = 0",
            station(&CAM_A.replace("rate_hz = 30", "rate_hz = 0")),
            13,
            "service[0].camera.rate_hz",
        ),
        (
            "rate_hz = -5",
            station(&CAM_A.replace("rate_hz = 30", "rate_hz = -5")),
            13,
            "service[0].camera.rate_hz",
        ),
        (
            "rate_hz = nan",
            station(&CAM_A.replace("rate_hz = 30", "rate_hz = nan")),
            13,
            "service[0].camera.rate_hz",
        ),
        (
            "rate_hz = 1001",
            station(&CAM_A.replace("rate_hz = 30", "rate_hz = 1001")),
            13,
            "service[0].camera.rate_hz",
        ),
        (
            "rate_hz a string",
            station(&CAM_A.replace("rate_hz = 30", "rate_hz = \"30\"")),
            13,
            "service[0].camera.rate_hz",
        ),
        (
            "width = 0",
            station(&CAM_A.replace("width = 640", "width = 0")),
            11,
            "service[0].camera.width",
        ),
        (
            "width = -1",
            station(&CAM_A.replace("width = 640", "width = -1")),
            11,
            "service[0].camera.width",
        ),
        (
            "height = 9000",
            station(&CAM_A.replace("height = 480", "height = 9000")),
            12,
            "service[0].camera.height",
        ),
        (
            "bad pixel format",
            station(&CAM_A.replace("rgb8", "yuv")),
            14,
            "service[0].camera.pixel_format",
        ),
        (
            "bad camera name",
            station(&CAM_A.replace("cam_a", "Cam-A")),
            9,
            "service[0].camera.name",
        ),
        (
            "max_readers = 17",
            station(&format!("{CAM_A}max_readers = 17\n")),
            15,
            "service[0].camera.max_readers",
        ),
        (
            "cycle a->b->a",
            station(&format!(
                "{}{}",
                svc("a", "depends_on = [\"b\"]\n"),
                svc("b", "depends_on = [\"a\"]\n")
            )),
            8,
            "service[0].depends_on",
        ),
        (
            "cycle a->b->c->a, reported at its first service",
            station(&format!(
                "{}{}{}{}",
                svc("x", ""),
                svc("a", "depends_on = [\"x\", \"b\"]\n"),
                svc("b", "depends_on = [\"c\"]\n"),
                svc("c", "depends_on = [\"a\"]\n")
            )),
            11,
            "service[1].depends_on",
        ),
        (
            "unknown dependency",
            station(&svc("a", "depends_on = [\"ghost\"]\n")),
            8,
            "service[0].depends_on",
        ),
        (
            "depends on itself",
            station(&svc("a", "depends_on = [\"a\"]\n")),
            8,
            "service[0].depends_on",
        ),
        (
            "rt_priority = 120",
            station(&svc("a", "rt_priority = 120\n")),
            8,
            "service[0].rt_priority",
        ),
        (
            "rt_priority = -1",
            station(&svc("a", "rt_priority = -1\n")),
            8,
            "service[0].rt_priority",
        ),
        (
            "cpu_affinity 1024",
            station(&svc("a", "cpu_affinity = [0, 1024]\n")),
            8,
            "service[0].cpu_affinity",
        ),
        (
            "restart.policy inline",
            station(&svc("a", "restart = { policy = \"sometimes\" }\n")),
            8,
            "service[0].restart.policy",
        ),
        (
            "restart.policy table",
            station(&svc("a", "[service.restart]\npolicy = \"sometimes\"\n")),
            9,
            "service[0].restart.policy",
        ),
        (
            "backoff_max < backoff_initial",
            station(&svc(
                "a",
                "[service.restart]\nbackoff_initial_ms = 500\nbackoff_max_ms = 100\n",
            )),
            10,
            "service[0].restart.backoff_max_ms",
        ),
        (
            "max_restarts = 0",
            station(&svc("a", "restart = { max_restarts = 0 }\n")),
            8,
            "service[0].restart.max_restarts",
        ),
        (
            "iceoryx2_config missing",
            "[station]\nname = \"t\"\niceoryx2_config = \"missing.toml\"\n".into(),
            3,
            "station.iceoryx2_config",
        ),
        (
            "bad station name",
            "[station]\nname = \"Sim Station\"\niceoryx2_config = \"iceoryx2.toml\"\n".into(),
            2,
            "station.name",
        ),
        (
            "ipc_prefix too long",
            station("").replace("\n\n", &format!("\nipc_prefix = \"{}\"\n", "p".repeat(33))),
            4,
            "station.ipc_prefix",
        ),
        (
            "stop_timeout_ms = 0",
            station("").replace("\n\n", "\nstop_timeout_ms = 0\n"),
            4,
            "station.stop_timeout_ms",
        ),
        ("no station table", svc("a", ""), 1, "station"),
        (
            "rt_required not a boolean",
            station(CAM_A).replace("\n\n", "\nrt_required = \"yes\"\n"),
            4,
            "station.rt_required",
        ),
        (
            "rt_required with no real-time service",
            station(CAM_A).replace("\n\n", "\nrt_required = true\n"),
            4,
            "station.rt_required",
        ),
    ];

    let fx = Fixture::new();
    std::fs::write(fx.dir.join("bin/plain"), "").unwrap(); // in the search dir, no execute bit
    let mut failures = Vec::new();
    for (what, text, line, field) in &cases {
        match fx.load(text) {
            Ok(_) => failures.push(format!("{what}: parsed, expected an error")),
            Err(e) => {
                let shown = e.to_string();
                // One error: one line, starting with the file name.
                let one = !shown.contains('\n')
                    && shown.starts_with(&fx.dir.join("station.toml").display().to_string());
                if e.line != *line || !e.field.contains(field) || !one || e.message.is_empty() {
                    failures.push(format!(
                        "{what}: want line {line} field ~{field:?}, got {shown:?}"
                    ));
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases wrong:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}

#[test]
fn cycle_message_names_services() {
    let fx = Fixture::new();
    let text = station(&format!(
        "{}{}{}",
        svc("a", "depends_on = [\"b\"]\n"),
        svc("b", "depends_on = [\"c\"]\n"),
        svc("c", "depends_on = [\"a\"]\n")
    ));
    let e = fx.load(&text).unwrap_err();
    assert_eq!((e.line, e.field.as_str()), (8, "service[0].depends_on"));
    assert!(e.message.contains("a -> b -> c -> a"), "{e}");
}

#[test]
fn negative_unsigned_names_field() {
    let fx = Fixture::new();
    let e = fx
        .load(&station(&CAM_A.replace("width = 640", "width = -1")))
        .unwrap_err();
    assert_eq!(e.field, "service[0].camera.width");
    assert!(e.message.contains("-1"), "{e}");
}

#[test]
fn missing_file_is_file_error() {
    let fx = Fixture::new();
    let e = Station::load(&fx.dir.join("nope.toml"), &[]).unwrap_err();
    assert_eq!((e.line, e.field.as_str()), (0, "(file)"));
}

#[test]
fn valid_three_camera_station() {
    let fx = Fixture::new();
    let text = station(&format!(
        "{CAM_A}{CAM_B}{}",
        CAM_A
            .replace("\"a\"", "\"c\"")
            .replace("cam_a", "cam_c")
            .replace("rate_hz = 30", "rate_hz = 15\nmax_readers = 2")
    ));
    let st = fx.load(&text).unwrap();
    assert_eq!(st.name, "t");
    assert_eq!(st.path, fx.dir.join("station.toml"));
    assert_eq!(st.dir, fx.dir);
    assert_eq!(st.ipc_prefix, "iox2_");
    assert_eq!(st.ipc_root, PathBuf::from("/tmp/iceoryx2"));
    assert_eq!(st.heartbeat_timeout, Duration::from_millis(1000));
    assert_eq!(st.ready_timeout, Duration::from_millis(10_000));
    assert_eq!(st.stop_timeout, Duration::from_millis(3000));
    assert_eq!(st.start_order, vec![0, 1, 2]);

    let cams: Vec<_> = st
        .cameras()
        .map(|(s, c)| (s.name.as_str(), c.name.as_str()))
        .collect();
    assert_eq!(cams, [("a", "cam_a"), ("b", "cam_b"), ("c", "cam_c")]);

    let a = st.service("a").unwrap();
    assert_eq!(a.binary, fx.dir.join("bin/camera"));
    assert_eq!(a.restart.policy, RestartPolicy::OnFailure);
    assert_eq!(a.restart.max_restarts, 10);
    assert_eq!(a.rt_priority, 0);
    let cam = a.camera.as_ref().unwrap();
    assert_eq!(cam.source, CameraSource::Synthetic);
    assert_eq!(cam.rate_hz, 30.0); // written as an integer
    assert_eq!(cam.max_readers, 4);
    assert_eq!(cam.frame_bytes(), 640 * 480 * 3);
    assert_eq!(
        st.service("b")
            .unwrap()
            .camera
            .as_ref()
            .unwrap()
            .pixel_format,
        PixelFormat::Gray8
    );
    assert_eq!(
        st.service("b")
            .unwrap()
            .camera
            .as_ref()
            .unwrap()
            .frame_bytes(),
        640 * 480
    );
    let c = st.service("c").unwrap().camera.clone().unwrap();
    assert_eq!(
        (c.max_readers, c.period()),
        (2, Duration::from_secs_f64(1.0 / 15.0))
    );
    assert!(st.service("nope").is_none());
}

#[test]
fn start_order_respects_dependencies_and_file_order() {
    let fx = Fixture::new();
    let text = station(&format!(
        "{}{}{}{}{}",
        svc("web", "depends_on = [\"db\", \"cache\"]\n"),
        svc("db", ""),
        svc("log", ""),
        svc("cache", "depends_on = [\"db\"]\n"),
        svc("ui", "depends_on = [\"web\"]\n"),
    ));
    let st = fx.load(&text).unwrap();
    let names: Vec<&str> = st
        .start_order
        .iter()
        .map(|&i| st.services[i].name.as_str())
        .collect();
    assert_eq!(names, ["db", "log", "cache", "web", "ui"]);
    assert_eq!(st.services[0].depends_on, ["db", "cache"]);
}

#[test]
fn relative_paths_resolve_against_station_dir() {
    let fx = Fixture::new();
    let tool = fx.executable("tools/grab");
    std::fs::create_dir_all(fx.dir.join("conf")).unwrap();
    std::fs::write(fx.dir.join("conf/ice.toml"), "").unwrap();
    let text = "[station]\nname = \"t\"\niceoryx2_config = \"conf/ice.toml\"\nipc_root = \"shm\"\n\
        ipc_prefix = \"Test_1\"\nstop_timeout_ms = 250\n\n\
        [[service]]\nname = \"a\"\nbinary = \"tools/grab\"\nargs = [\"--x\", \"1\"]\nenv = { K = \"v\" }\n\
        critical = true\ncpu_affinity = [0, 3]\nrt_priority = 80\n\
        restart = { policy = \"always\", backoff_initial_ms = 50, backoff_max_ms = 2000, max_restarts = 100 }\n";
    // parse() takes its paths from `path`, not from the current directory.
    let st = Station::parse(text, &fx.dir.join("station.toml"), &[]).unwrap();
    assert_eq!(st.iceoryx2_config, fx.dir.join("conf/ice.toml"));
    assert_eq!(st.ipc_root, fx.dir.join("shm"));
    assert_eq!(st.ipc_prefix, "Test_1");
    assert_eq!(st.stop_timeout, Duration::from_millis(250));
    let a = &st.services[0];
    assert_eq!(a.binary, tool);
    assert_eq!(a.args, ["--x", "1"]);
    assert_eq!(a.env.get("K").map(String::as_str), Some("v"));
    assert!(a.critical);
    assert_eq!(a.cpu_affinity, [0, 3]);
    assert_eq!(a.rt_priority, 80);
    assert_eq!(a.restart.policy, RestartPolicy::Always);
    assert_eq!(a.restart.backoff_initial, Duration::from_millis(50));
    assert_eq!(a.restart.backoff_max, Duration::from_millis(2000));
    assert_eq!(a.restart.max_restarts, 100);
    assert!(a.camera.is_none());
}

#[test]
fn bare_binaries_use_search_dirs_in_order() {
    let fx = Fixture::new();
    // First dir: a non-executable `grab` (skipped); second and third: executables.
    std::fs::create_dir_all(fx.dir.join("d1")).unwrap();
    std::fs::write(fx.dir.join("d1/grab"), "").unwrap();
    let second = fx.executable("d2/grab");
    fx.executable("d3/grab");
    let text = station(&svc("a", "").replace("\"tool\"", "\"grab\""));
    let dirs = [fx.dir.join("d1"), fx.dir.join("d2"), fx.dir.join("d3")];
    let st = Station::parse(&text, &fx.dir.join("station.toml"), &dirs).unwrap();
    assert_eq!(st.services[0].binary, second);

    // Not in any search dir: $PATH is the fallback (`sh` is on every Unix).
    let text = station(&svc("a", "").replace("\"tool\"", "\"sh\""));
    let st = Station::parse(&text, &fx.dir.join("station.toml"), &dirs).unwrap();
    assert!(st.services[0].binary.is_absolute() && st.services[0].binary.ends_with("sh"));
}

#[test]
fn max_restarts_zero_allowed_with_never() {
    let fx = Fixture::new();
    let st = fx
        .load(&station(&svc(
            "a",
            "restart = { policy = \"never\", max_restarts = 0 }\n",
        )))
        .unwrap();
    assert_eq!(st.services[0].restart.policy, RestartPolicy::Never);
    assert_eq!(st.services[0].restart.max_restarts, 0);
}

#[test]
fn default_station_file_parses() {
    let fx = Fixture::new();
    for service_binary in [
        "bin/sim",
        "bin/arm",
        "bin/hand",
        "bin/policy",
        "bin/executor",
        "bin/recorder",
        "bin/viewer",
        "bin/teleop",
    ] {
        fx.executable(service_binary);
    }
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/station.toml");
    let st = Station::load(&path, &fx.bin_dirs()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(st.name, "sim-station");
    assert!(st.iceoryx2_config.ends_with("configs/iceoryx2.toml"));
    // The robot comes up before its controllers.
    let position = |name: &str| {
        st.start_order
            .iter()
            .position(|&i| st.services[i].name == name)
    };
    assert!(position("sim").unwrap() < position("arm").unwrap());
    let cams: Vec<_> = st
        .cameras()
        .map(|(s, c)| (s.name.as_str(), c.name.as_str()))
        .collect();
    assert_eq!(
        cams,
        [
            ("camera_wrist_top", "wrist_top"),
            ("camera_wrist_bottom", "wrist_bottom"),
            ("camera_overhead", "overhead")
        ]
    );
    for (s, c) in st.cameras() {
        assert_eq!(s.binary, fx.dir.join("bin/camera"));
        assert_eq!(
            (c.width, c.height, c.rate_hz, c.pixel_format, c.max_readers),
            (224, 224, 15.0, PixelFormat::Rgb8, 4)
        );
        assert_eq!(s.restart.policy, RestartPolicy::Always);
        assert_eq!(
            (s.restart.backoff_initial, s.restart.backoff_max),
            (Duration::from_millis(50), Duration::from_millis(2000))
        );
        assert_eq!(s.restart.max_restarts, 100);
        assert_eq!(s.cpu_affinity, [1]);
        assert!(!s.critical);
    }
}

#[test]
fn rt_required_is_off_unless_the_station_sets_it() {
    let fx = Fixture::new();
    let rt = svc("loop", "rt_priority = 10\n");
    assert!(!fx.load(&station(&rt)).unwrap().rt_required);
    let required = station(&rt).replace("\n\n", "\nrt_required = true\n");
    assert!(
        fx.load(&required)
            .unwrap_or_else(|e| panic!("{e}"))
            .rt_required
    );
}

#[test]
fn missing_station_table_is_a_top_level_field() {
    let fx = Fixture::new();
    let e = fx.load(&svc("a", "")).unwrap_err();
    assert_eq!((e.line, e.field.as_str()), (1, "station"), "{e}");
}

#[test]
fn a_v4l2_camera_names_its_device() {
    let fixture = Fixture::new();
    let text = station(&format!(
        "{}device = \"/dev/video2\"\n",
        CAM_A.replace("\"synthetic\"", "\"v4l2\"")
    ));
    let station = fixture.load(&text).unwrap();
    let (_, cam) = station.cameras().next().unwrap();
    assert_eq!(cam.source, CameraSource::V4l2);
    assert_eq!(cam.device.as_deref(), Some(Path::new("/dev/video2")));
}

/// Service `p` (lines 5-8 under `station`) with a policy table on lines 9-10 (+ `extra`). Its
/// role is "external": a policy's camera and robot-state reads are not what these tests are about.
fn policy_svc(name: &str, checkpoint: &str, extra: &str) -> String {
    format!(
        "[[service]]\nname = \"{name}\"\nbinary = \"tool\"\nrole = \"external\"\n[service.policy]\ncheckpoint = \"{checkpoint}\"\n{extra}"
    )
}

#[test]
fn a_policy_table_resolves_its_checkpoint_against_the_station_file() {
    let fx = Fixture::new();
    std::fs::create_dir_all(fx.dir.join("policies/a")).unwrap();
    let st = fx
        .load(&station(&policy_svc("policy", "policies/a", "")))
        .unwrap_or_else(|e| panic!("{e}"));
    let p = st.services[0].policy.as_ref().expect("policy table");
    assert_eq!(p.checkpoint, fx.dir.join("policies/a"));
    assert_eq!(p.chunk_budget, Duration::from_millis(667));
    let st = fx
        .load(&station(&policy_svc(
            "policy",
            "policies/a",
            "chunk_budget_ms = 400\n",
        )))
        .unwrap();
    assert_eq!(
        st.services[0].policy.as_ref().unwrap().chunk_budget,
        Duration::from_millis(400)
    );
    assert!(
        fx.load(&station(&svc("a", ""))).unwrap().services[0]
            .policy
            .is_none()
    );
}

#[test]
fn bad_policy_tables_name_line_and_field() {
    let fx = Fixture::new();
    std::fs::create_dir_all(fx.dir.join("policies/a")).unwrap();
    std::fs::write(fx.dir.join("policies/file"), "").unwrap();
    let cases: Vec<(&str, String, usize, &str, String)> = vec![
        (
            "missing checkpoint directory",
            station(&policy_svc("policy", "policies/nope", "")),
            10,
            "service[0].policy.checkpoint",
            format!(
                "checkpoint {} does not exist",
                fx.dir.join("policies/nope").display()
            ),
        ),
        (
            "checkpoint is a file",
            station(&policy_svc("policy", "policies/file", "")),
            10,
            "service[0].policy.checkpoint",
            "is not a directory".into(),
        ),
        (
            "zero budget",
            station(&policy_svc("policy", "policies/a", "chunk_budget_ms = 0\n")),
            11,
            "service[0].policy.chunk_budget_ms",
            "must be > 0".into(),
        ),
        (
            "unknown field",
            station(&policy_svc("policy", "policies/a", "budget = 3\n")),
            11,
            "service[0].policy.budget",
            "unknown field".into(),
        ),
        (
            "no checkpoint",
            station("[[service]]\nname = \"p\"\nbinary = \"camera\"\n[service.policy]\n"),
            8,
            "service[0].policy.checkpoint",
            "missing field".into(),
        ),
        (
            "two policy services",
            station(&format!(
                "{}{}",
                policy_svc("one", "policies/a", ""),
                policy_svc("two", "policies/a", "")
            )),
            15,
            "service[1].policy",
            "service `one` is already the station's policy".into(),
        ),
    ];
    for (what, text, line, field, message) in cases {
        let e = fx.load(&text).expect_err(what);
        assert_eq!((e.line, e.field.as_str()), (line, field), "{what}: {e}");
        assert!(e.message.contains(&message), "{what}: {e}");
        assert!(
            e.to_string().starts_with(&format!(
                "{}:{line}:",
                fx.dir.join("station.toml").display()
            )),
            "{what}: {e}"
        );
    }
}

#[test]
fn an_ipc_root_too_long_for_the_event_sockets_is_refused_by_name() {
    let fx = Fixture::new();
    let header = |root: &str| {
        format!(
            "[station]\nname = \"t\"\niceoryx2_config = \"iceoryx2.toml\"\nipc_prefix = \"recipe_\"\n\
             ipc_root = {root:?}\n\n{}",
            svc("a", "")
        )
    };
    // 107 bytes = root + '/' + prefix (7) + 45: a root of 54 bytes is the longest that works.
    let fits = format!("/{}", "r".repeat(53));
    assert!(fx.load(&header(&fits)).is_ok());
    let long = format!("/{}", "r".repeat(54));
    let e = fx.load(&header(&long)).unwrap_err();
    assert_eq!((e.line, e.field.as_str()), (5, "station.ipc_root"));
    assert!(
        e.message.contains("55 bytes") && e.message.contains("at most 54 bytes"),
        "{e}"
    );
}
