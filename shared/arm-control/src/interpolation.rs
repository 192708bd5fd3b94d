//! 15 Hz stamped targets to a 1 kHz setpoint, and the watchdog that holds on a stale stream.
//!
//! Stamps are `CLOCK_MONOTONIC` nanoseconds (the message's stamp, docs/architecture.md section 2).
//! The setpoint at time `t` is interpolated between the last two targets (lerp position, slerp
//! orientation, lerp gains) and held at the newest after its stamp. [`SetpointSource`] asks for the
//! setpoint at `now - playback_delay` so that, when targets are stamped with the time they were
//! sent, there is a segment to interpolate along instead of a 15 Hz staircase.
//!
//! A stamp ahead of the controller's clock is refused beyond [`SetpointSourceConfig::max_stamp_lead_ns`]
//! and taken as "now" within it: held as is, one bad stamp far in the future would make every
//! later target "not newer" and wedge the arm in Hold; held at now, any target stamped after the
//! controller's clock at its arrival is newer than everything held, so no sequence of targets
//! can keep a fresh one out.

use nalgebra::Isometry3;

use crate::error::TargetRejected;
use crate::rotation::slerp_shortest;
use crate::{CartesianTarget, ImpedanceGains};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedTarget {
    pub stamp_ns: u64,
    pub target: CartesianTarget,
}

/// The last two accepted targets.
#[derive(Debug, Clone, Default)]
pub struct TargetInterpolator {
    older: Option<StampedTarget>,
    newest: Option<StampedTarget>,
}

impl TargetInterpolator {
    /// Accepts a finite target strictly newer than the newest held.
    pub fn push(&mut self, stamped: StampedTarget) -> Result<(), TargetRejected> {
        if !stamped.target.is_valid() {
            return Err(TargetRejected::NonFinite);
        }
        if let Some(newest) = self.newest
            && stamped.stamp_ns <= newest.stamp_ns
        {
            return Err(TargetRejected::NotNewer {
                stamp_ns: stamped.stamp_ns,
                newest_ns: newest.stamp_ns,
            });
        }
        self.older = self.newest;
        self.newest = Some(stamped);
        Ok(())
    }

    pub fn clear(&mut self) {
        self.older = None;
        self.newest = None;
    }

    pub fn newest(&self) -> Option<&StampedTarget> {
        self.newest.as_ref()
    }

    /// The setpoint at `t_ns`: the older target before its stamp, interpolated between the two
    /// stamps, the newest after; `None` before any target arrived.
    pub fn setpoint_at(&self, t_ns: u64) -> Option<CartesianTarget> {
        let newest = self.newest?;
        let Some(older) = self.older else {
            return Some(newest.target);
        };
        if t_ns >= newest.stamp_ns {
            return Some(newest.target);
        }
        if t_ns <= older.stamp_ns {
            return Some(older.target);
        }
        // push() keeps newest.stamp > older.stamp, so the span is > 0.
        let fraction = (t_ns - older.stamp_ns) as f64 / (newest.stamp_ns - older.stamp_ns) as f64;
        Some(interpolate(&older.target, &newest.target, fraction))
    }
}

fn interpolate(from: &CartesianTarget, to: &CartesianTarget, fraction: f64) -> CartesianTarget {
    let position = from
        .ee_in_base
        .translation
        .vector
        .lerp(&to.ee_in_base.translation.vector, fraction);
    let rotation = slerp_shortest(&from.ee_in_base.rotation, &to.ee_in_base.rotation, fraction);
    let mut gains = from.gains;
    gains.filter_toward(&to.gains, fraction);
    CartesianTarget::new(Isometry3::from_parts(position.into(), rotation), gains)
}

/// Whether the arm follows the target stream or holds still.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlMode {
    /// Following the interpolated targets.
    Track,
    /// No target yet, or the newest is older than the timeout: holding the pose measured when
    /// the hold began.
    Hold,
}

/// Decides Track or Hold from the age of the newest target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Watchdog {
    timeout_ns: u64,
}

impl Watchdog {
    pub fn new(timeout_ns: u64) -> Self {
        Self { timeout_ns }
    }

    pub fn timeout_ns(&self) -> u64 {
        self.timeout_ns
    }

    /// A stamp from the future (clock skew) counts as fresh.
    pub fn mode(&self, now_ns: u64, newest_stamp_ns: Option<u64>) -> ControlMode {
        match newest_stamp_ns {
            Some(stamp_ns) if now_ns.saturating_sub(stamp_ns) <= self.timeout_ns => {
                ControlMode::Track
            }
            _ => ControlMode::Hold,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetpointSourceConfig {
    /// Newest target older than this -> Hold (default 100 ms).
    pub watchdog_timeout_ns: u64,
    /// The setpoint is taken at `now - playback_delay_ns` (default one 15 Hz period); 0 if the
    /// publisher stamps targets with the time they are to be reached and sends them ahead.
    pub playback_delay_ns: u64,
    /// How far a target's stamp may lead the controller's clock (default 5 ms). Publisher and
    /// controller read one `CLOCK_MONOTONIC`, so a lead is only the time a state waited to be
    /// answered plus jitter; more is a broken stamp and is refused.
    pub max_stamp_lead_ns: u64,
}

impl Default for SetpointSourceConfig {
    fn default() -> Self {
        Self {
            watchdog_timeout_ns: 100_000_000,
            playback_delay_ns: 66_666_667,
            max_stamp_lead_ns: 5_000_000,
        }
    }
}

/// What the guard and law get this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    pub target: CartesianTarget,
    pub mode: ControlMode,
}

/// Interpolator + watchdog + held pose: the 1 kHz loop's source of setpoints.
#[derive(Debug, Clone)]
pub struct SetpointSource {
    config: SetpointSourceConfig,
    watchdog: Watchdog,
    interpolator: TargetInterpolator,
    mode: ControlMode,
    /// Latched when Hold begins, so the hold does not follow a drifting measurement.
    held: Option<CartesianTarget>,
    /// Gains used while holding: the last ones received (defaults before any).
    hold_gains: ImpedanceGains,
    rejected_count: u64,
    /// Of `rejected_count`: stamps too far ahead of the controller's clock.
    from_the_future_count: u64,
}

impl SetpointSource {
    pub fn new(config: SetpointSourceConfig, hold_gains: ImpedanceGains) -> Self {
        Self {
            config,
            watchdog: Watchdog::new(config.watchdog_timeout_ns),
            interpolator: TargetInterpolator::default(),
            mode: ControlMode::Hold,
            held: None,
            hold_gains,
            rejected_count: 0,
            from_the_future_count: 0,
        }
    }

    /// A target from `arm/target`, arriving at `now_ns` on the controller's clock. Rejected
    /// targets (NaN, not newer, stamped more than `max_stamp_lead_ns` ahead of `now_ns`) are
    /// counted and dropped; a stamp ahead by less is held as `now_ns` (see the module docs).
    pub fn push(&mut self, stamped: StampedTarget, now_ns: u64) -> Result<(), TargetRejected> {
        let result = self.admit(stamped, now_ns);
        match result {
            Ok(()) => self.hold_gains = stamped.target.gains,
            Err(TargetRejected::FromTheFuture { .. }) => {
                self.rejected_count += 1;
                self.from_the_future_count += 1;
            }
            Err(_) => self.rejected_count += 1,
        }
        result
    }

    fn admit(&mut self, mut stamped: StampedTarget, now_ns: u64) -> Result<(), TargetRejected> {
        if !stamped.target.is_valid() {
            return Err(TargetRejected::NonFinite);
        }
        let max_lead_ns = self.config.max_stamp_lead_ns;
        if stamped.stamp_ns > now_ns.saturating_add(max_lead_ns) {
            return Err(TargetRejected::FromTheFuture {
                stamp_ns: stamped.stamp_ns,
                now_ns,
                max_lead_ns,
            });
        }
        stamped.stamp_ns = stamped.stamp_ns.min(now_ns);
        self.interpolator.push(stamped)
    }

    /// The setpoint for this tick. `measured_ee_in_base` is latched when a hold begins.
    pub fn setpoint(&mut self, now_ns: u64, measured_ee_in_base: &Isometry3<f64>) -> Setpoint {
        let newest_stamp_ns = self.interpolator.newest().map(|t| t.stamp_ns);
        let mode = self.watchdog.mode(now_ns, newest_stamp_ns);
        let playback_ns = now_ns.saturating_sub(self.config.playback_delay_ns);
        match (self.mode, mode) {
            (ControlMode::Track, ControlMode::Hold) | (ControlMode::Hold, ControlMode::Hold) => {
                let held = *self
                    .held
                    .get_or_insert(CartesianTarget::new(*measured_ee_in_base, self.hold_gains));
                self.mode = ControlMode::Hold;
                return Setpoint {
                    target: held,
                    mode: ControlMode::Hold,
                };
            }
            (ControlMode::Hold, ControlMode::Track) => {
                self.resume_from_held(playback_ns, measured_ee_in_base)
            }
            (ControlMode::Track, ControlMode::Track) => {}
        }
        self.mode = ControlMode::Track;
        let target = self
            .interpolator
            .setpoint_at(playback_ns)
            // Track implies a newest target exists; holding the measured pose is the safe answer
            // should that ever change.
            .unwrap_or(CartesianTarget::new(*measured_ee_in_base, self.hold_gains));
        Setpoint {
            target,
            mode: ControlMode::Track,
        }
    }

    /// Replaces the pre-outage history by the held pose at the present playback time, so the
    /// setpoint starts where the arm is and moves on to the fresh target.
    fn resume_from_held(&mut self, playback_ns: u64, measured_ee_in_base: &Isometry3<f64>) {
        let held = self
            .held
            .take()
            .unwrap_or(CartesianTarget::new(*measured_ee_in_base, self.hold_gains));
        let Some(fresh) = self.interpolator.newest().copied() else {
            return;
        };
        self.interpolator.clear();
        if playback_ns < fresh.stamp_ns {
            // Both pushes are finite and strictly increasing: they cannot be rejected.
            let _ = self.interpolator.push(StampedTarget {
                stamp_ns: playback_ns,
                target: held,
            });
        }
        let _ = self.interpolator.push(fresh);
    }

    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    pub fn rejected_count(&self) -> u64 {
        self.rejected_count
    }

    /// Targets refused for a stamp too far ahead of the controller's clock (also in
    /// [`Self::rejected_count`]).
    pub fn from_the_future_count(&self) -> u64 {
        self.from_the_future_count
    }

    /// The newest target held (its stamp at most the controller's clock when it arrived).
    pub fn newest(&self) -> Option<&StampedTarget> {
        self.interpolator.newest()
    }

    /// Forget all targets and hold from the next tick (e.g. on take-over).
    pub fn reset(&mut self) {
        self.interpolator.clear();
        self.held = None;
        self.mode = ControlMode::Hold;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    const MS: u64 = 1_000_000;

    fn target(x: f64, yaw: f64) -> CartesianTarget {
        CartesianTarget::new(
            Isometry3::from_parts(
                Translation3::new(x, 0.0, 0.4),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            ),
            ImpedanceGains::DEFAULT,
        )
    }

    fn stamped(stamp_ns: u64, x: f64, yaw: f64) -> StampedTarget {
        StampedTarget {
            stamp_ns,
            target: target(x, yaw),
        }
    }

    #[test]
    fn midpoint_is_linear_in_position_and_slerp_in_orientation() {
        let mut interpolator = TargetInterpolator::default();
        assert!(interpolator.setpoint_at(0).is_none());
        interpolator.push(stamped(100 * MS, 0.4, 0.0)).unwrap();
        interpolator.push(stamped(200 * MS, 0.6, 1.0)).unwrap();
        let mid = interpolator.setpoint_at(150 * MS).unwrap();
        assert!((mid.ee_in_base.translation.x - 0.5).abs() < 1e-12);
        assert!((mid.ee_in_base.rotation.angle() - 0.5).abs() < 1e-12);
        let quarter = interpolator.setpoint_at(125 * MS).unwrap();
        assert!((quarter.ee_in_base.translation.x - 0.45).abs() < 1e-12);
        // Before the older stamp: the older; after the newest: the newest (held).
        assert_eq!(interpolator.setpoint_at(50 * MS).unwrap(), target(0.4, 0.0));
        assert_eq!(
            interpolator.setpoint_at(900 * MS).unwrap(),
            target(0.6, 1.0)
        );
    }

    #[test]
    fn stale_out_of_order_and_nan_targets_are_rejected() {
        let mut interpolator = TargetInterpolator::default();
        interpolator.push(stamped(100 * MS, 0.4, 0.0)).unwrap();
        assert!(matches!(
            interpolator.push(stamped(100 * MS, 0.5, 0.0)),
            Err(TargetRejected::NotNewer { .. })
        ));
        assert!(matches!(
            interpolator.push(stamped(90 * MS, 0.5, 0.0)),
            Err(TargetRejected::NotNewer { .. })
        ));
        assert_eq!(
            interpolator.push(stamped(110 * MS, f64::NAN, 0.0)),
            Err(TargetRejected::NonFinite)
        );
        assert_eq!(
            interpolator.setpoint_at(200 * MS).unwrap(),
            target(0.4, 0.0)
        );
    }

    #[test]
    fn watchdog_trips_after_the_timeout() {
        let watchdog = Watchdog::new(100 * MS);
        assert_eq!(watchdog.mode(0, None), ControlMode::Hold);
        assert_eq!(watchdog.mode(150 * MS, Some(50 * MS)), ControlMode::Track);
        assert_eq!(watchdog.mode(151 * MS, Some(50 * MS)), ControlMode::Hold);
        assert_eq!(watchdog.mode(10 * MS, Some(50 * MS)), ControlMode::Track);
    }

    #[test]
    fn holds_measured_pose_when_stale_and_resumes_from_it_without_jump() {
        let config = SetpointSourceConfig::default();
        let mut source = SetpointSource::new(config, ImpedanceGains::DEFAULT);
        let measured_at_start = target(0.3, 0.0).ee_in_base;
        // No target yet: hold the measured pose.
        let first = source.setpoint(0, &measured_at_start);
        assert_eq!(first.mode, ControlMode::Hold);
        assert_eq!(first.target.ee_in_base, measured_at_start);

        // Targets at 15 Hz, stamped when sent.
        let period = 66_666_667;
        let mut now = 1_000 * MS;
        for k in 0..10 {
            source
                .push(stamped(now, 0.4 + 0.001 * k as f64, 0.0), now)
                .unwrap();
            for _ in 0..66 {
                assert_eq!(
                    source.setpoint(now, &measured_at_start).mode,
                    ControlMode::Track
                );
                now += MS;
            }
            now = 1_000 * MS + (k + 1) * period;
        }

        // Stream stops: after 100 ms, Hold at the pose measured then, not at the old target.
        let measured_when_stale = target(0.41, 0.2).ee_in_base;
        let last_stamp = source.interpolator.newest().unwrap().stamp_ns;
        now = last_stamp + 101 * MS;
        let hold = source.setpoint(now, &measured_when_stale);
        assert_eq!(hold.mode, ControlMode::Hold);
        assert_eq!(hold.target.ee_in_base, measured_when_stale);
        // The hold is latched: a drifting measurement does not move it.
        now += 500 * MS;
        assert_eq!(
            source
                .setpoint(now, &target(0.5, 0.0).ee_in_base)
                .target
                .ee_in_base,
            measured_when_stale
        );

        // Stream resumes far away: the first setpoint is the held pose, then it moves on
        // continuously and reaches the fresh target one playback delay later.
        source.push(stamped(now, 0.6, 0.0), now).unwrap();
        let resumed = source.setpoint(now, &target(0.5, 0.0).ee_in_base);
        assert_eq!(resumed.mode, ControlMode::Track);
        assert!(
            (resumed.target.ee_in_base.translation.vector - measured_when_stale.translation.vector)
                .norm()
                < 1e-12
        );
        let mut previous = resumed.target.ee_in_base.translation.x;
        let span_m = 0.6 - 0.41;
        let max_step_m = span_m / (config.playback_delay_ns as f64 / MS as f64) + 1e-9;
        for _ in 0..70 {
            now += MS;
            let x = source
                .setpoint(now, &measured_when_stale)
                .target
                .ee_in_base
                .translation
                .x;
            assert!(
                (x - previous).abs() <= max_step_m,
                "step {} m",
                x - previous
            );
            previous = x;
        }
        assert!((previous - 0.6).abs() < 1e-12);
    }
    #[test]
    fn a_stamp_far_ahead_is_refused_and_counted_and_wedges_nothing() {
        let config = SetpointSourceConfig::default();
        let mut source = SetpointSource::new(config, ImpedanceGains::DEFAULT);
        let now = 1_000 * MS;
        let lead = config.max_stamp_lead_ns;
        for stamp_ns in [now + lead + 1, u64::MAX] {
            assert_eq!(
                source.push(stamped(stamp_ns, 0.5, 0.0), now),
                Err(TargetRejected::FromTheFuture {
                    stamp_ns,
                    now_ns: now,
                    max_lead_ns: lead
                })
            );
        }
        assert_eq!(source.from_the_future_count(), 2);
        assert_eq!(source.rejected_count(), 2);
        assert!(source.newest().is_none());
        // The next target stamped now is taken and tracked.
        source.push(stamped(now, 0.45, 0.0), now).unwrap();
        let measured = target(0.4, 0.0).ee_in_base;
        assert_eq!(source.setpoint(now, &measured).mode, ControlMode::Track);
    }

    #[test]
    fn a_stamp_slightly_ahead_is_held_as_now_so_the_next_fresh_one_is_newer() {
        let mut source =
            SetpointSource::new(SetpointSourceConfig::default(), ImpedanceGains::DEFAULT);
        let now = 1_000 * MS;
        source.push(stamped(now + 4 * MS, 0.5, 0.0), now).unwrap();
        assert_eq!(source.newest().unwrap().stamp_ns, now);
        // One tick later a target stamped then is newer, though older than the first's stamp.
        source.push(stamped(now + MS, 0.45, 0.0), now + MS).unwrap();
        assert_eq!(source.newest().unwrap().target, target(0.45, 0.0));
        assert_eq!(source.rejected_count(), 0);
    }
}
