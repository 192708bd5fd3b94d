use super::*;
use nalgebra::{Translation3, UnitQuaternion, Vector3};

/// An episode whose end effector moves 1 cm per frame along the base's x, turned 90 degrees
/// about z (so the base frame's x is the world's y), the target 2 cm ahead of the pose, the hand
/// joints at frame / 100, and one 2x1 camera whose pixels are the frame number.
fn episode(len: usize) -> Episode {
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    let at = |x: f64| Isometry3::from_parts(Translation3::new(x, 0.0, 0.5), turn);
    let hand = |f: usize| [f as f64 / 100.0; HAND_ACTUATED];
    Episode {
        index: 7,
        observed: (0..len)
            .map(|f| PoseHand {
                pose: at(0.01 * f as f64),
                hand_rad: hand(f),
            })
            .collect(),
        commanded: (0..len)
            .map(|f| PoseHand {
                pose: at(0.01 * f as f64 + 0.02),
                hand_rad: hand(f + 1),
            })
            .collect(),
        cameras: vec![CameraFrames {
            key: "observation.images.top".into(),
            width: 2,
            height: 1,
            frames: (0..len).map(|f| vec![f as u8; 6]).collect(),
        }],
    }
}

fn close(a: f32, b: f64) -> bool {
    (a as f64 - b).abs() < 1e-6
}

#[test]
fn rows_are_relative_to_the_last_observed_pose_in_its_frame() {
    let e = episode(10);
    e.check().unwrap();
    let s = e.sample(5, Horizons { obs: 2, action: 3 });
    assert_eq!((s.episode, s.frame), (7, 5));
    // The newest state row is the base itself: no translation, the identity's 6D rotation.
    let newest = s.state[1];
    assert!(newest[..3].iter().all(|v| close(*v, 0.0)), "{newest:?}");
    assert_eq!(&newest[3..9], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    // The world's -x (one frame back) is the base frame's +y after a 90 degree turn about z:
    // T_rel = R^T (T_k - T_t) with R a quarter turn.
    let older = s.state[0];
    assert!(
        close(older[0], 0.0) && close(older[1], 0.01) && close(older[2], 0.0),
        "{older:?}"
    );
    assert!(close(older[9], 0.04) && close(newest[9], 0.05));
    // Targets 2, 3, 4 cm ahead along the world's x: the base frame's -y.
    for (i, row) in s.action.iter().enumerate() {
        let ahead = 0.02 + 0.01 * i as f64;
        assert!(
            close(row[0], 0.0) && close(row[1], -ahead),
            "action {i}: {row:?}"
        );
        assert!(
            close(row[9], (5 + i + 1) as f64 / 100.0),
            "action {i}: {row:?}"
        );
    }
    assert_eq!(s.action_is_pad, vec![false; 3]);
    assert_eq!(s.images[0][0], &[4u8; 6][..]);
    assert_eq!(s.images[1][0], &[5u8; 6][..]);
}

#[test]
fn the_first_frame_repeats_before_the_start_and_the_last_target_pads_the_end() {
    let e = episode(4);
    let first = e.sample(0, Horizons { obs: 2, action: 2 });
    assert_eq!(first.state[0], first.state[1]);
    assert_eq!(first.images[0][0], first.images[1][0]);
    let last = e.sample(3, Horizons { obs: 2, action: 3 });
    assert_eq!(last.action_is_pad, vec![false, true, true]);
    assert_eq!(last.action[1], last.action[0]);
    assert_eq!(last.action[2], last.action[0]);
}

#[test]
fn stats_span_the_rows_and_leave_padding_out() {
    let episodes = vec![episode(6)];
    let refs = sample_refs(&episodes);
    assert_eq!(refs.len(), 6);
    let h = Horizons { obs: 2, action: 3 };
    let stats = Stats::over(&episodes, &refs, h).unwrap();
    assert_eq!(stats.samples, 6);
    // State y: 0 (the base) to 0.01 (one frame back); action y: -0.02 (next target) to -0.04.
    assert!(
        close(stats.state.min[1], 0.0) && close(stats.state.max[1], 0.01),
        "{stats:?}"
    );
    assert!(close(stats.action.max[1], -0.02), "{stats:?}");
    assert!(close(stats.action.min[1], -0.04), "{stats:?}");
    // Hand joints: observed 0..0.05, targets 0.01..0.06.
    assert!(close(stats.state.min[9], 0.0) && close(stats.state.max[9], 0.05));
    assert!(close(stats.action.min[9], 0.01) && close(stats.action.max[9], 0.06));
    assert!(Stats::over(&episodes, &[], h).is_none());
}

#[test]
fn a_broken_episode_is_named() {
    let mut e = episode(3);
    e.commanded.pop();
    assert_eq!(
        e.check(),
        Err(SampleError::Lengths {
            episode: 7,
            observed: 3,
            commanded: 2
        })
    );
    let mut e = episode(3);
    e.cameras[0].frames[2].pop();
    assert!(matches!(
        e.check(),
        Err(SampleError::FrameSize { frame: 2, .. })
    ));
    let mut e = episode(3);
    e.cameras[0].frames.pop();
    assert!(
        e.check()
            .unwrap_err()
            .to_string()
            .contains("observation.images.top")
    );
    assert!(check_horizons(Horizons { obs: 0, action: 4 }).is_err());
}

#[test]
fn the_ablations_representations_put_the_rows_in_their_frames() {
    let e = episode(10);
    let h = Horizons { obs: 2, action: 3 };
    assert_eq!(
        e.sample_in(5, h, ActionBase::LastObserved).action,
        e.sample(5, h).action
    );
    // Absolute: the base frame's own coordinates; a server decodes with the identity.
    let a = e.sample_in(5, h, ActionBase::Absolute);
    assert_eq!(a.base, Isometry3::identity());
    assert!(
        close(a.state[1][0], 0.05) && close(a.state[1][2], 0.5),
        "{:?}",
        a.state[1]
    );
    assert!(
        close(a.action[0][0], 0.07) && close(a.action[2][0], 0.09),
        "{:?}",
        a.action
    );
    // The quarter turn about z: the rotation's first column is the base's y.
    assert!(
        close(a.action[0][3], 0.0) && close(a.action[0][4], 1.0),
        "{:?}",
        a.action[0]
    );
    // First commanded pose (the known bug): the first action row is the identity, the state
    // still relative to the last observed pose, the server's base that pose too.
    let f = e.sample_in(5, h, ActionBase::FirstCommanded);
    assert_eq!(f.state, e.sample(5, h).state);
    assert_eq!(f.base, e.observed[5].pose);
    assert!(
        f.action[0][..3].iter().all(|v| close(*v, 0.0)),
        "{:?}",
        f.action[0]
    );
    assert_eq!(&f.action[0][3..9], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    // The next targets 1 and 2 cm on along the world's x: the turned frame's -y.
    assert!(
        close(f.action[1][1], -0.01) && close(f.action[2][1], -0.02),
        "{:?}",
        f.action
    );
    for repr in ActionBase::ALL {
        assert_eq!(ActionBase::parse(repr.name()), Some(repr));
    }
}
