//! The shipped hand file loads and its tendon model round-trips; a wrong file is refused with
//! an error that names the field.

use station_msgs::HAND_ACTUATED;
use std::path::Path;
use tendon_hand::{HandFileError, HandModel, TendonKinematics};

const HAND_FILE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../configs/hands/tendon_hand/tendon_hand.toml"
);

fn shipped() -> String {
    std::fs::read_to_string(HAND_FILE).unwrap()
}

fn invalid(text: &str) -> (String, String) {
    match HandModel::parse(text, Path::new("hand.toml")) {
        Err(HandFileError::Invalid { field, message, .. }) => (field, message),
        other => panic!("expected a field error, got {other:?}"),
    }
}

#[test]
fn the_shipped_hand_has_16_servos_and_32_tendons_and_round_trips() {
    let model = HandModel::load(Path::new(HAND_FILE)).unwrap();
    assert_eq!(model.servos.len(), 16);
    assert_eq!(model.tendons.len(), 32);
    let k = TendonKinematics::new(&model).unwrap();
    let q: [f64; HAND_ACTUATED] = std::array::from_fn(|j| 0.1 + 0.05 * j as f64);
    let mut tendon = vec![0.0; k.tendons()];
    let mut servo = vec![0.0; k.servos()];
    k.joints_to_tendons(&q, &mut tendon);
    k.tendons_to_servos(&tendon, &mut servo);
    let mut back = vec![0.0; k.tendons()];
    k.servos_to_tendons(&servo, &mut back);
    for (a, b) in tendon.iter().zip(&back) {
        assert!(
            (a - b).abs() < 1e-12,
            "an antagonistic pair disagrees: {a} vs {b}"
        );
    }
    let q_back = k.tendons_to_joints(&back);
    for j in 0..HAND_ACTUATED {
        assert!(
            (q_back[j] - q[j]).abs() < 1e-9,
            "joint {j}: {} vs {}",
            q_back[j],
            q[j]
        );
    }
    // The index's abduction/MCP servos (the first two: groups in name order), flexing the MCP
    // turns both the same way, abduction apart.
    assert_eq!((model.servos[0].id, model.servos[1].id), (5, 6));
    let (a, b) = (k.servo_per_joint(0), k.servo_per_joint(1));
    assert_eq!((a[5], b[5]), (-1.0, -1.0));
    assert_eq!((a[4], b[4]), (0.625, -0.625));
    let limits = k.servo_torque_limits_nm(&[1.0; HAND_ACTUATED]);
    assert!(
        limits.iter().all(|&c| c.is_finite() && c > 0.0),
        "{limits:?}"
    );
}

#[test]
fn a_servo_id_used_twice_is_refused() {
    let text = shipped().replace("motor_ids = [5, 6, 7]", "motor_ids = [5, 6, 3]");
    let text = text.replace(
        "motor_map = [5, 5, 6, 6, 7, 7]",
        "motor_map = [5, 5, 6, 6, 3, 3]",
    );
    let (field, message) = invalid(&text);
    assert_eq!(field, "muscle_groups.thumb.motor_ids[2]");
    assert!(
        message.contains("servo id 3 is already in muscle group index"),
        "{message}"
    );
}

#[test]
fn a_tendon_on_a_servo_of_another_group_is_refused() {
    let text = shipped().replace(
        "motor_map = [5, 5, 6, 6, 7, 7]",
        "motor_map = [5, 5, 6, 6, 7, 8]",
    );
    let (field, message) = invalid(&text);
    assert_eq!(field, "muscle_groups.index.motor_map[5]");
    assert!(
        message.contains("servo 8 is not in this group's motor_ids"),
        "{message}"
    );
}

#[test]
fn a_joint_in_two_groups_is_refused() {
    let text = shipped().replace("joint_ids = [4, 5, 6]", "joint_ids = [4, 5, 3]");
    let (field, message) = invalid(&text);
    // Groups are read in name order: index claims joint 3 before the thumb does.
    assert_eq!(field, "muscle_groups.thumb.joint_ids[3]");
    assert!(
        message.contains("joint 3 (thumb_ip) is already in muscle group index"),
        "{message}"
    );
}

#[test]
fn a_moment_arm_row_that_does_not_match_the_joints_is_refused() {
    let text = shipped()
        .replace("joint_ids = [0, 1, 2, 3]", "joint_ids = [0, 1, 2]")
        .replace("    [-7.0, 0.0, 0.0, 0.0],", "    [-7.0, 0.0, 0.0],");
    let (field, message) = invalid(&text);
    // The thumb's other rows still have four entries: the first one found is named.
    assert_eq!(field, "muscle_groups.thumb.moment_arms_mm[1]");
    assert!(
        message.contains("has 4 entries, joint_ids has 3"),
        "{message}"
    );
}

#[test]
fn tendons_that_cannot_tell_two_joints_apart_are_refused() {
    // The index PIP tendons no longer cross the PIP: its angle is not in any tendon's length.
    let text = shipped().replacen("    [0.0, -6.0, -6.0],", "    [0.0, -6.0, 0.0],", 1);
    let text = text.replacen("    [0.0, 6.0, 6.0],", "    [0.0, 6.0, 0.0],", 1);
    let model = HandModel::parse(&text, Path::new("hand.toml")).unwrap();
    match TendonKinematics::new(&model) {
        Err(HandFileError::Invalid { field, message, .. }) => {
            assert_eq!(field, "muscle_groups.index.moment_arms_mm");
            assert!(
                message.contains("index_abd, index_mcp, index_pip"),
                "{message}"
            );
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_zero_outside_its_limits_and_a_zero_spool_are_refused() {
    let text = shipped().replacen("[-2500, 2500]", "[100, 2500]", 1);
    let (field, message) = invalid(&text);
    assert_eq!(field, "muscle_groups.thumb.position_limits_count[0]");
    assert!(message.contains("must hold the zero"), "{message}");
    let text = shipped().replacen(
        "spool_rad_mm = [8.0, -8.0,",
        "spool_rad_mm = [0.0, -8.0,",
        1,
    );
    let (field, _) = invalid(&text);
    assert_eq!(field, "muscle_groups.thumb.spool_rad_mm[0]");
}
