//! Round trips on random poses, Gram-Schmidt of perturbed 6D, and parity with the NumPy reference
//! (tools/reference/pose_reference.py, fixtures in tools/reference/fixtures/poses).

use action_repr::nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use action_repr::*;
use rand_core::{RngCore, SeedableRng};
use rand_xoshiro::SplitMix64;
use station_msgs::Pose;

/// Seeded draws (SplitMix64, the workspace's one family), so a failing case replays.
struct Rng(SplitMix64);

impl Rng {
    fn new(seed: u64) -> Self {
        Rng(SplitMix64::seed_from_u64(seed))
    }

    fn uniform(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    fn pose(&mut self) -> Isometry3<f64> {
        let t = Translation3::new(
            self.range(-1.0, 1.0),
            self.range(-1.0, 1.0),
            self.range(0.0, 1.0),
        );
        let axis = Vector3::new(
            self.range(-1.0, 1.0),
            self.range(-1.0, 1.0),
            self.range(-1.0, 1.0),
        );
        let r = UnitQuaternion::from_scaled_axis(axis.normalize() * self.range(-3.1, 3.1));
        Isometry3::from_parts(t, r)
    }
}

fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

#[test]
fn relative_and_absolute_round_trip() {
    let mut rng = Rng::new(7);
    for _ in 0..1000 {
        let (base, pose) = (rng.pose(), rng.pose());
        let rel = relative(&base, &pose);
        let (dt, dr) = pose_error(&absolute(&base, &rel), &pose);
        assert!(dt < 1e-9 && dr < 1e-9, "{dt} m, {dr} rad");
        // The relative pose is the pose seen from the base frame.
        let (dt, dr) = pose_error(&rel, &(base.inverse() * pose));
        assert!(dt < 1e-9 && dr < 1e-9, "{dt} m, {dr} rad");
    }
    // The base relative to itself is the identity.
    let base = rng.pose();
    let (dt, dr) = pose_error(&relative(&base, &base), &Isometry3::identity());
    assert!(dt < 1e-12 && dr < 1e-7);
}

#[test]
fn rot6d_round_trip_and_layout() {
    let mut rng = Rng::new(11);
    for _ in 0..1000 {
        let r = rng.pose().rotation;
        let d = rot6d_from_quaternion(&r);
        let m = r.to_rotation_matrix();
        // [r1, r2]: the first two columns.
        for i in 0..3 {
            assert_eq!(d[i], m[(i, 0)]);
            assert_eq!(d[3 + i], m[(i, 1)]);
        }
        let back = quaternion_from_rot6d(&d).unwrap();
        assert!(back.angle_to(&r) < 1e-9);
    }
}

#[test]
fn rows_round_trip() {
    let mut rng = Rng::new(13);
    for _ in 0..200 {
        let (base, pose) = (rng.pose(), rng.pose());
        let hand: [f64; 16] = std::array::from_fn(|_| rng.range(-0.3, 1.6));
        let row = encode_state_row(&base, &pose, &hand);
        let mut arm = [0.0; ARM_DIM];
        arm.copy_from_slice(&row[..ARM_DIM]);
        let (dt, dr) = pose_error(&decode_arm(&base, &arm).unwrap(), &pose);
        assert!(dt < 1e-9 && dr < 1e-9);
        assert_eq!(&row[HAND_AT..], &hand);
        // Through the f32 of a chunk: exact up to f32 rounding.
        let (p, h) = decode_action_row(&base, &encode_action_row(&base, &pose, &hand)).unwrap();
        let (dt, dr) = pose_error(&p, &pose);
        assert!(dt < 1e-6 && dr < 1e-5, "{dt} m, {dr} rad");
        assert!(h.iter().zip(&hand).all(|(a, b)| (a - b).abs() < 1e-6));
        // And on message poses.
        let (bp, pp) = (pose_from_isometry(&base), pose_from_isometry(&pose));
        let row2 = encode_state_row_pose(&bp, &pp, &hand).unwrap();
        assert!(row2.iter().zip(&row).all(|(a, b)| (a - b).abs() < 1e-12));
        let (p2, _) = decode_action_row_pose(&bp, &encode_action_row(&base, &pose, &hand)).unwrap();
        let (dt, dr) = pose_error(&isometry_from_pose(&p2).unwrap(), &pose);
        assert!(dt < 1e-6 && dr < 1e-5);
    }
}

fn assert_proper_rotation(m: &Matrix3<f64>) {
    assert!(
        (m.transpose() * m - Matrix3::identity()).norm() < 1e-12,
        "{m}"
    );
    assert!(
        (m.determinant() - 1.0).abs() < 1e-12,
        "det {}",
        m.determinant()
    );
}

#[test]
fn gram_schmidt_of_a_perturbed_6d_is_a_proper_rotation() {
    let mut rng = Rng::new(17);
    for _ in 0..1000 {
        let mut d = rot6d_from_quaternion(&rng.pose().rotation);
        let scale = rng.range(0.3, 3.0);
        for v in &mut d {
            *v = *v * scale + rng.range(-0.2, 0.2);
        }
        let r = rotation_from_rot6d(&d).unwrap();
        assert_proper_rotation(r.matrix());
        // The first column keeps the direction of the first input column.
        let a1 = Vector3::new(d[0], d[1], d[2]).normalize();
        assert!((r.matrix().column(0) - a1).norm() < 1e-12);
    }
}

#[test]
fn degenerate_input_is_refused() {
    assert!(rotation_from_rot6d(&[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]).is_err());
    assert!(rotation_from_rot6d(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]).is_err());
    assert!(rotation_from_rot6d(&[f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0]).is_err());
    let mut row = [0.0f32; ROW_DIM];
    row[3] = 1.0;
    row[7] = 1.0;
    assert!(decode_action_row(&Isometry3::identity(), &row).is_ok());
    row[12] = f32::INFINITY;
    assert!(matches!(
        decode_action_row(&Isometry3::identity(), &row),
        Err(ReprError::NotFinite { index: 12, .. })
    ));
    let bad = Pose {
        orientation_xyzw: [0.0; 4],
        ..Default::default()
    };
    assert!(isometry_from_pose(&bad).is_err());
}

#[test]
fn the_pose_conversion_refuses_non_unit_quaternions_and_round_trips() {
    let pose = |orientation_xyzw: [f64; 4]| Pose {
        position_m: [0.4, -0.1, 0.3],
        orientation_xyzw,
    };
    for bad in [
        [0.0, 0.0, 0.0, 2.0],
        [0.0, 0.0, 0.0, 0.5],
        [0.0, 0.0, f64::INFINITY, 1.0],
    ] {
        assert!(isometry_from_pose(&pose(bad)).is_err(), "{bad:?}");
    }
    let mut position = pose([0.0, 0.0, 0.0, 1.0]);
    position.position_m[2] = f64::NAN;
    assert!(isometry_from_pose(&position).is_err());
    // A rounded unit quaternion is taken and normalised.
    let rounded = pose([0.0, 1.0004, 0.0, 0.0]);
    let back = pose_from_isometry(&isometry_from_pose(&rounded).unwrap());
    assert_eq!(back.position_m, rounded.position_m);
    let q = back.orientation_xyzw;
    assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-12);
    assert!((q[1].abs() - 1.0).abs() < 1e-12, "{q:?}");
}

// ---- parity with the NumPy reference ----

fn fixtures() -> serde_json::Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tools/reference/fixtures/poses/poses.json"
    );
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{path}: {e} (make it with tools/reference/pose_reference.py)"));
    serde_json::from_str(&text).expect("poses.json is JSON")
}

fn floats<const N: usize>(v: &serde_json::Value, key: &str) -> [f64; N] {
    let list = v[key].as_array().unwrap_or_else(|| panic!("{key} missing"));
    assert_eq!(list.len(), N, "{key}");
    std::array::from_fn(|i| list[i].as_f64().unwrap())
}

fn msg_pose(v: &serde_json::Value, prefix: &str) -> Pose {
    Pose {
        position_m: floats(v, &format!("{prefix}position_m")),
        orientation_xyzw: floats(v, &format!("{prefix}orientation_xyzw")),
    }
}

#[test]
fn state_rows_match_the_reference() {
    let f = fixtures();
    let cases = f["state"].as_array().unwrap();
    assert!(cases.len() >= 20);
    for (k, c) in cases.iter().enumerate() {
        let hand: [f64; 16] = floats(c, "hand_rad");
        let want: [f64; 25] = floats(c, "row");
        let got =
            encode_state_row_pose(&msg_pose(c, "base_"), &msg_pose(c, "pose_"), &hand).unwrap();
        for i in 0..25 {
            assert!(
                (got[i] - want[i]).abs() < 1e-12,
                "case {k} element {i}: {} vs reference {}",
                got[i],
                want[i]
            );
        }
    }
}

#[test]
fn action_rows_match_the_reference() {
    let f = fixtures();
    let cases = f["action"].as_array().unwrap();
    assert!(cases.len() >= 20);
    for (k, c) in cases.iter().enumerate() {
        let wide: [f64; 25] = floats(c, "row");
        let row: [f32; 25] = wide.map(|v| v as f32);
        let base = isometry_from_pose(&msg_pose(c, "base_")).unwrap();
        let (pose, hand) = decode_action_row(&base, &row).unwrap();
        let want_t: [f64; 3] = floats(c, "position_m");
        let want_r: [f64; 9] = floats(c, "rotation_row_major");
        let want_r = Matrix3::from_row_slice(&want_r);
        let got_r = pose.rotation.to_rotation_matrix().into_inner();
        assert!(
            (pose.translation.vector - Vector3::from(want_t)).norm() < 1e-12,
            "case {k}"
        );
        assert!(
            (got_r - want_r).norm() < 1e-12,
            "case {k}: {got_r} vs {want_r}"
        );
        let want_h: [f64; 16] = floats(c, "hand_rad");
        // serde_json's default float parsing may be one ulp off the text.
        assert!(
            hand.iter().zip(&want_h).all(|(a, b)| (a - b).abs() < 1e-12),
            "case {k}"
        );
    }
}

#[test]
fn gram_schmidt_matches_the_reference() {
    let f = fixtures();
    let cases = f["gram_schmidt"].as_array().unwrap();
    assert!(cases.len() >= 10);
    for (k, c) in cases.iter().enumerate() {
        let d: [f64; 6] = floats(c, "rot6d");
        let want = Matrix3::from_row_slice(&floats::<9>(c, "rotation_row_major"));
        let got = rotation_from_rot6d(&d).unwrap().into_inner();
        assert!((got - want).norm() < 1e-12, "case {k}: {got} vs {want}");
        assert_proper_rotation(&got);
    }
}
