//! `[service.arm]`'s robot settings: the FCI session, the collision thresholds and the payload,
//! with their defaults and the errors that name a bad value.

use station_config::{CollisionThresholds, ConfigError, ErrorRecovery, HAND_PAYLOAD, Station};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Fixture(PathBuf);

impl Fixture {
    fn new() -> Fixture {
        use std::os::unix::fs::PermissionsExt;
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "station-config-franka-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("bin")).unwrap();
        let arm = dir.join("bin").join("arm");
        std::fs::write(&arm, "#!/bin/sh\n").unwrap();
        std::fs::set_permissions(&arm, std::fs::Permissions::from_mode(0o755)).unwrap();
        std::fs::write(dir.join("iceoryx2.toml"), "").unwrap();
        Fixture(dir)
    }

    /// A station of one franka arm with `tables` after its `[service.arm]` line.
    fn load(&self, tables: &str) -> Result<Station, ConfigError> {
        let path = self.0.join("station.toml");
        let text = format!(
            "[station]\nname = \"t\"\niceoryx2_config = \"iceoryx2.toml\"\n\
             [[service]]\nname = \"arm\"\nbinary = \"arm\"\n\
             [service.arm]\nbackend = \"franka\"\nrobot_ip = \"127.0.0.1\"\n{tables}"
        );
        std::fs::write(&path, text).unwrap();
        Station::load(&path, &[self.0.join("bin")])
    }

    fn arm(&self, tables: &str) -> station_config::ArmSpec {
        self.load(tables)
            .unwrap()
            .service("arm")
            .unwrap()
            .arm
            .clone()
            .unwrap()
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn defaults_are_manual_recovery_franka_ros_thresholds_and_the_hand() {
    let arm = Fixture::new().arm("");
    assert_eq!(arm.franka.fci_port, 1337);
    assert_eq!(arm.franka.error_recovery, ErrorRecovery::Manual);
    assert_eq!(arm.franka.collision, CollisionThresholds::FRANKA_ROS);
    assert_eq!(arm.load, HAND_PAYLOAD);
}

#[test]
fn the_session_settings_are_read() {
    let arm = Fixture::new().arm(
        "fci_port = 41337\nerror_recovery = \"on_start\"\n\
         [service.arm.collision]\ncollision_torque_nm = [30, 30, 28, 28, 26, 24, 22]\n\
         collision_force = [30.0, 30.0, 30.0, 35.0, 35.0, 35.0]\n\
         [service.arm.load]\nmass_kg = 1.2\ncom_in_flange_m = [0.0, 0.0, 0.05]\n\
         inertia_kg_m2 = [0.002, 0.002, 0.001, 0.0, 0.0, 0.0]\n",
    );
    assert_eq!(arm.franka.fci_port, 41337);
    assert_eq!(arm.franka.error_recovery, ErrorRecovery::OnStart);
    let c = arm.franka.collision;
    assert_eq!(c.collision_torque_nm[6], 22.0);
    assert_eq!(
        c.contact_torque_nm,
        CollisionThresholds::FRANKA_ROS.contact_torque_nm
    );
    assert_eq!(c.collision_force[3], 35.0);
    assert_eq!(arm.load.mass_kg, 1.2);
    assert_eq!(arm.load.com_in_flange_m, [0.0, 0.0, 0.05]);
}

fn refused(tables: &str) -> ConfigError {
    Fixture::new().load(tables).unwrap_err()
}

#[test]
fn bad_thresholds_name_the_field_and_the_joint() {
    let e = refused("[service.arm.collision]\ncontact_torque_nm = [20.0, 20.0, 18.0]\n");
    assert_eq!(e.field, "service[0].arm.collision.contact_torque_nm", "{e}");
    assert!(e.message.contains("needs 7 numbers, got 3"), "{e}");
    assert_eq!(e.line, 11, "{e}");
    let e = refused(
        "[service.arm.collision]\ncollision_force = [20.0, 20.0, 20.0, 25.0, -1.0, 25.0]\n",
    );
    assert_eq!(e.field, "service[0].arm.collision.collision_force", "{e}");
    assert!(e.message.contains("[4] must be > 0"), "{e}");
    let e = refused(
        "[service.arm.collision]\ncollision_torque_nm = [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 500.0]\n",
    );
    assert!(e.message.contains("at most 100"), "{e}");
    // A contact threshold above its collision threshold (the default 20 Nm on joint 1).
    let e = refused(
        "[service.arm.collision]\ncollision_torque_nm = [10.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0]\n",
    );
    assert_eq!(e.field, "service[0].arm.collision.contact_torque_nm", "{e}");
    assert!(
        e.message
            .contains("[0] 20 is above collision_torque_nm[0] 10"),
        "{e}"
    );
    let e = refused("[service.arm.collision]\ncontact_torq = [1.0]\n");
    assert!(e.message.contains("contact_torq"), "{e}");
}

#[test]
fn bad_loads_and_sessions_name_the_field() {
    let load = |mass: &str, com: &str, inertia: &str| {
        refused(&format!(
            "[service.arm.load]\nmass_kg = {mass}\ncom_in_flange_m = {com}\ninertia_kg_m2 = {inertia}\n"
        ))
    };
    let ok_inertia = "[0.002, 0.002, 0.001, 0.0, 0.0, 0.0]";
    let e = load("4.0", "[0.0, 0.0, 0.05]", ok_inertia);
    assert_eq!(e.field, "service[0].arm.load.mass_kg", "{e}");
    assert!(e.message.contains("at most 3"), "{e}");
    let e = load("0.7", "[0.0, 0.0, 77.0]", ok_inertia);
    assert_eq!(e.field, "service[0].arm.load.com_in_flange_m", "{e}");
    assert!(e.message.contains("not mm?"), "{e}");
    let e = load(
        "0.7",
        "[0.0, 0.0, 0.05]",
        "[0.002, 0.002, -0.001, 0.0, 0.0, 0.0]",
    );
    assert_eq!(e.field, "service[0].arm.load.inertia_kg_m2", "{e}");
    assert!(e.message.contains("principal moment is negative"), "{e}");
    let e = load(
        "0.7",
        "[0.0, 0.0, 0.05]",
        "[0.001, 0.001, 0.005, 0.0, 0.0, 0.0]",
    );
    assert!(
        e.message.contains("exceeds the sum of the other two"),
        "{e}"
    );
    let e = refused("[service.arm.load]\nmass_kg = 0.7\n");
    assert_eq!(e.field, "service[0].arm.load", "{e}");
    assert!(e.message.contains("together"), "{e}");
    let e = refused("fci_port = 70000\n");
    assert_eq!(e.field, "service[0].arm.fci_port", "{e}");
    let e = refused("error_recovery = \"always\"\n");
    assert!(
        e.message.contains("manual") && e.message.contains("on_start"),
        "{e}"
    );
}
