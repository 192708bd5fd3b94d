//! The hand law against the sim `World`, in process and in sim time: it follows a grasp pose,
//! the DIP coupling holds, the watchdog holds and resumes without a jump, NaN targets are
//! refused, targets are clamped to the model's limits (which the constants match).

mod common;

use common::Rig;
use hand::{HandLawConfig, Q_MAX, Q_MIN, coupling_errors};
use sim::Scene;
use station_msgs::ControlMode;

/// Thumb opposed and flexed, fingers curled (a power-grasp pose), abduction a little spread.
const GRASP_POSE: [f64; 16] = [
    1.2, 0.5, 0.6, 0.6, // thumb
    0.1, 1.0, 1.2, // index
    0.0, 1.1, 1.2, // middle
    -0.1, 1.1, 1.3, // ring
    -0.2, 1.2, 1.3, // little
];

#[test]
fn the_hand_follows_a_grasp_pose_and_the_dip_follows_the_pip() {
    let mut rig = Rig::new(Scene::Table, 1);
    let mut worst_coupling: f64 = 0.0;
    for k in 0..1500 {
        rig.step(Some(GRASP_POSE), None);
        for e in coupling_errors(&rig.hand_state.joints_rad) {
            worst_coupling = worst_coupling.max(e);
        }
        // The hardware starts braked; the first command releases it.
        let want = if k == 0 {
            ControlMode::Braked
        } else {
            ControlMode::Tracking
        };
        assert_eq!(rig.last_tick.unwrap().mode, want, "tick {k}");
    }
    let q = rig.hand_state.actuated_rad;
    for i in 0..16 {
        assert!(
            (q[i] - GRASP_POSE[i]).abs() < 0.05,
            "joint {} ({}) at {:.4}, target {:.4}",
            i,
            hand::law::ACTUATED_NAMES[i],
            q[i],
            GRASP_POSE[i]
        );
    }
    assert!(
        worst_coupling < 0.05,
        "|dip - pip| reached {worst_coupling:.4} rad"
    );
    eprintln!(
        "after 1.5 s: worst error {:.4} rad, worst |dip - pip| {worst_coupling:.4} rad",
        (0..16)
            .map(|i| (q[i] - GRASP_POSE[i]).abs())
            .fold(0.0, f64::max)
    );
}

#[test]
fn a_step_target_is_rate_limited() {
    let mut rig = Rig::new(Scene::Table, 1);
    let mut target = [0.0; 16];
    target[5] = 1.5; // index MCP
    let mut max_setpoint_step: f64 = 0.0;
    let mut prev = rig.law.setpoint()[5];
    for _ in 0..200 {
        rig.step(Some(target), None);
        let sp = rig.law.setpoint()[5];
        max_setpoint_step = max_setpoint_step.max((sp - prev).abs());
        prev = sp;
    }
    assert!(
        max_setpoint_step <= 0.003 + 1e-12,
        "setpoint moved {max_setpoint_step} rad in one tick"
    );
    // 0.2 s at 3 rad/s (the first tick follows the braked start pose).
    assert!((prev - 0.6).abs() < 0.005, "{prev}");
}

#[test]
fn a_stale_target_holds_the_measured_pose_and_resumes_without_a_jump() {
    let mut rig = Rig::new(Scene::Table, 2);
    let far = GRASP_POSE;
    // Targets for 100 ms, then silence: the hand is still moving (rate limit) when they go stale.
    for _ in 0..100 {
        rig.step(Some(far), None);
    }
    let mut hold_start = None;
    for k in 0..600u64 {
        rig.step(None, None);
        let tick = rig.last_tick.unwrap();
        if tick.mode == ControlMode::Hold && hold_start.is_none() {
            hold_start = Some((k, tick.setpoint_rad));
        }
    }
    let (k, held) = hold_start.expect("the watchdog went to Hold");
    // The last target was stamped at state 99; stale once a state is more than 200 ms newer.
    assert!(
        (199..=201).contains(&k),
        "hold began {} ms after the last target",
        k + 1
    );
    assert!(
        held.iter().zip(&far).any(|(h, f)| (h - f).abs() > 0.2),
        "the hold latched the measured pose, not the target"
    );
    let q = rig.hand_state.actuated_rad;
    for i in 0..16 {
        assert!(
            (q[i] - held[i]).abs() < 0.05,
            "joint {i} drifted from the held {:.3} to {:.3}",
            held[i],
            q[i]
        );
    }
    assert_eq!(rig.law.mode(), ControlMode::Hold);
    // Resume: the setpoint starts at the held pose and moves at the rate limit; torques are smooth.
    let mut prev_sp = *rig.law.setpoint();
    let mut prev_tau = rig.last_tick.unwrap().tau_nm;
    let (mut max_dsp, mut max_dtau): (f64, f64) = (0.0, 0.0);
    for _ in 0..1500 {
        rig.step(Some(far), None);
        let tick = rig.last_tick.unwrap();
        assert_eq!(tick.mode, ControlMode::Tracking);
        for i in 0..16 {
            max_dsp = max_dsp.max((tick.setpoint_rad[i] - prev_sp[i]).abs());
            max_dtau = max_dtau.max((tick.tau_nm[i] - prev_tau[i]).abs());
        }
        prev_sp = tick.setpoint_rad;
        prev_tau = tick.tau_nm;
    }
    assert!(
        max_dsp <= 0.003 + 1e-9,
        "setpoint jumped {max_dsp} rad in a tick"
    );
    assert!(max_dtau < 0.1, "torque jumped {max_dtau} Nm in a tick");
    let q = rig.hand_state.actuated_rad;
    for i in 0..16 {
        assert!(
            (q[i] - far[i]).abs() < 0.05,
            "joint {i} did not reach its target after the resume"
        );
    }
}

#[test]
fn nan_targets_are_refused_and_the_hand_keeps_its_target() {
    let mut rig = Rig::new(Scene::Table, 3);
    for _ in 0..1000 {
        rig.step(Some(GRASP_POSE), None);
    }
    let mut bad = GRASP_POSE;
    bad[6] = f64::NAN;
    bad[0] = f64::INFINITY;
    for _ in 0..500 {
        rig.step(Some(bad), None);
        assert!(rig.last_tick.unwrap().tau_nm.iter().all(|t| t.is_finite()));
    }
    assert_eq!(rig.law.counters().rejected_non_finite, 500);
    // The refused targets did not refresh the watchdog: the last good one went stale -> Hold.
    assert_eq!(rig.law.mode(), ControlMode::Hold);
    let q = rig.hand_state.actuated_rad;
    for i in 0..16 {
        assert!(
            (q[i] - GRASP_POSE[i]).abs() < 0.05,
            "joint {i} moved to {:.3}",
            q[i]
        );
    }
    assert_eq!(
        rig.world.rejected_commands(),
        0,
        "no non-finite torque reached the hardware"
    );
}

#[test]
fn targets_beyond_the_joint_limits_are_clamped() {
    let mut rig = Rig::with_config(Scene::Table, 4, HandLawConfig::default());
    let mut beyond = [0.0; 16];
    for i in 0..16 {
        beyond[i] = if i % 2 == 0 {
            Q_MAX[i] + 1.0
        } else {
            Q_MIN[i] - 1.0
        };
    }
    for _ in 0..1500 {
        rig.step(Some(beyond), None);
    }
    assert_eq!(rig.law.counters().clamped, 1500);
    let q = rig.hand_state.actuated_rad;
    for i in 0..16 {
        let want = beyond[i].clamp(Q_MIN[i], Q_MAX[i]);
        assert_eq!(rig.law.goal()[i], want);
        assert!(
            (q[i] - want).abs() < 0.05,
            "joint {i} at {:.3}, clamped target {want:.3}",
            q[i]
        );
    }
}

/// `range="a b"` of the joint named `name` in MJCF text, or of its default class.
fn xml_range(hand: &str, common: &str, name: &str) -> (f64, f64) {
    let tag_of = |text: &str, needle: &str| -> Option<String> {
        let at = text.find(needle)?;
        let start = text[..at].rfind('<').unwrap();
        let end = at + text[at..].find('>').unwrap();
        Some(text[start..end].to_string())
    };
    let attr = |tag: &str, key: &str| -> Option<String> {
        let k = format!(" {key}=\"");
        let at = tag.find(&k)? + k.len();
        Some(tag[at..at + tag[at..].find('"').unwrap()].to_string())
    };
    let tag = tag_of(hand, &format!("<joint name=\"{name}\"")).map(|_| {
        let at = hand.find(&format!("<joint name=\"{name}\"")).unwrap();
        hand[at..at + hand[at..].find('>').unwrap()].to_string()
    });
    let tag = tag.unwrap_or_else(|| panic!("joint {name} in hand.xml"));
    let range = attr(&tag, "range").unwrap_or_else(|| {
        let class = attr(&tag, "class").expect("a joint without a range has a class");
        let default = common.find(&format!("<default class=\"{class}\"")).unwrap();
        let joint = default + common[default..].find("<joint").unwrap();
        let joint_tag = &common[joint..joint + common[joint..].find('>').unwrap()];
        attr(joint_tag, "range").expect("the class gives a range")
    });
    let mut it = range.split_whitespace().map(|v| v.parse::<f64>().unwrap());
    (it.next().unwrap(), it.next().unwrap())
}

#[test]
fn the_limit_constants_match_the_model_xml() {
    let hand = include_str!("../../../shared/sim-scene/models/hand.xml");
    let common = include_str!("../../../shared/sim-scene/models/common.xml");
    assert_eq!(
        hand::law::ACTUATED_NAMES,
        sim::model::HAND_ACTUATED_NAMES,
        "same actuated order as the sim"
    );
    for (i, name) in hand::law::ACTUATED_NAMES.iter().enumerate() {
        let (lo, hi) = xml_range(hand, common, name);
        assert_eq!((Q_MIN[i], Q_MAX[i]), (lo, hi), "{name}");
    }
}
