//! `[service.arm]`'s robot settings: the FCI session (`fci_port`, `error_recovery`,
//! `[service.arm.collision]`) and the payload (`[service.arm.load]`), each value checked where it
//! is written.

use std::ops::Range;

use arm_control::Payload;
use arm_control::nalgebra::Matrix3;
use toml::Spanned;

use crate::raw::{RawArm, RawCollision, RawLoad};
use crate::{CollisionThresholds, Cx, FrankaSpec, MAX_PAYLOAD_KG, Res};

/// A payload's centre of mass further out than this is a typo, not a hand (m).
const MAX_COM_DISTANCE_M: f64 = 0.3;

impl Cx<'_> {
    pub(crate) fn franka_session(&self, i: usize, r: &RawArm) -> Res<FrankaSpec> {
        let f = |k: &str| format!("service[{i}].arm.{k}");
        let d = FrankaSpec::default();
        Ok(FrankaSpec {
            fci_port: match &r.fci_port {
                Some(v) => self.int(v, &f("fci_port"), 1, 65535)? as u16,
                None => d.fci_port,
            },
            error_recovery: r.error_recovery.unwrap_or(d.error_recovery),
            collision: match &r.collision {
                Some(c) => self.collision(i, c.get_ref())?,
                None => d.collision,
            },
        })
    }

    fn collision(&self, i: usize, r: &RawCollision) -> Res<CollisionThresholds> {
        let f = |k: &str| format!("service[{i}].arm.collision.{k}");
        let d = CollisionThresholds::FRANKA_ROS;
        let t = CollisionThresholds {
            contact_torque_nm: self.thresholds(
                &r.contact_torque_nm,
                &f("contact_torque_nm"),
                d.contact_torque_nm,
            )?,
            collision_torque_nm: self.thresholds(
                &r.collision_torque_nm,
                &f("collision_torque_nm"),
                d.collision_torque_nm,
            )?,
            contact_force: self.thresholds(
                &r.contact_force,
                &f("contact_force"),
                d.contact_force,
            )?,
            collision_force: self.thresholds(
                &r.collision_force,
                &f("collision_force"),
                d.collision_force,
            )?,
        };
        // Contact is reported before the robot stops, never after.
        self.contact_below_collision(
            &t.contact_torque_nm,
            &t.collision_torque_nm,
            &f("contact_torque_nm"),
            "collision_torque_nm",
            written_span(&r.contact_torque_nm, &r.collision_torque_nm),
        )?;
        self.contact_below_collision(
            &t.contact_force,
            &t.collision_force,
            &f("contact_force"),
            "collision_force",
            written_span(&r.contact_force, &r.collision_force),
        )?;
        Ok(t)
    }

    fn contact_below_collision(
        &self,
        contact: &[f64],
        collision: &[f64],
        contact_field: &str,
        collision_name: &str,
        span: Option<Range<usize>>,
    ) -> Res<()> {
        match (0..contact.len()).find(|&k| contact[k] > collision[k]) {
            Some(k) => Err(self.err(
                span.unwrap_or_default(),
                contact_field,
                format!(
                    "[{k}] {} is above {collision_name}[{k}] {}: contact must be reported before \
                     the robot stops",
                    contact[k], collision[k]
                ),
            )),
            None => Ok(()),
        }
    }

    /// `N` thresholds, each finite, > 0 and at most [`CollisionThresholds::MAX`].
    fn thresholds<const N: usize>(
        &self,
        v: &Option<Spanned<Vec<f64>>>,
        field: &str,
        default: [f64; N],
    ) -> Res<[f64; N]> {
        let Some(v) = v else { return Ok(default) };
        let values = self.exactly::<N>(v, field)?;
        let max = CollisionThresholds::MAX;
        if let Some((k, x)) = values
            .iter()
            .enumerate()
            .find(|(_, x)| !(x.is_finite() && **x > 0.0 && **x <= max))
        {
            return Err(self.err(
                v.span(),
                field,
                format!("[{k}] must be > 0 and at most {max}, got {x}"),
            ));
        }
        Ok(values)
    }

    fn exactly<const N: usize>(&self, v: &Spanned<Vec<f64>>, field: &str) -> Res<[f64; N]> {
        <[f64; N]>::try_from(v.get_ref().as_slice()).map_err(|_| {
            self.err(
                v.span(),
                field,
                format!("needs {N} numbers, got {}", v.get_ref().len()),
            )
        })
    }

    pub(crate) fn load(&self, i: usize, r: &RawLoad, table: Range<usize>) -> Res<Payload> {
        let f = |k: &str| format!("service[{i}].arm.load.{k}");
        // A load is one body: set all of it or none, so a hand's mass never pairs with another
        // body's centre of mass.
        let (Some(mass), Some(com), Some(inertia)) =
            (&r.mass_kg, &r.com_in_flange_m, &r.inertia_kg_m2)
        else {
            return Err(self.err(
                table,
                format!("service[{i}].arm.load"),
                "needs mass_kg, com_in_flange_m and inertia_kg_m2 together (one body)",
            ));
        };
        let mass_kg = self.bounded(
            &Some(mass.clone()),
            &f("mass_kg"),
            0.0,
            MAX_PAYLOAD_KG,
            true,
            "the Panda's rated payload",
        )?;
        let com_in_flange_m = self.exactly::<3>(com, &f("com_in_flange_m"))?;
        let distance = com_in_flange_m.iter().map(|c| c * c).sum::<f64>().sqrt();
        if !distance.is_finite() || distance > MAX_COM_DISTANCE_M {
            return Err(self.err(
                com.span(),
                f("com_in_flange_m"),
                format!(
                    "is {distance} m from the flange (at most {MAX_COM_DISTANCE_M} m; metres, not mm?)"
                ),
            ));
        }
        let inertia_kg_m2 = self.exactly::<6>(inertia, &f("inertia_kg_m2"))?;
        if let Some(problem) = inertia_problem(&inertia_kg_m2) {
            return Err(self.err(inertia.span(), f("inertia_kg_m2"), problem));
        }
        Ok(Payload {
            mass_kg,
            com_in_flange_m,
            inertia_kg_m2,
        })
    }
}

/// Where the pair was written: the first array if it was, else the second.
fn written_span(
    first: &Option<Spanned<Vec<f64>>>,
    second: &Option<Spanned<Vec<f64>>>,
) -> Option<Range<usize>> {
    first.as_ref().or(second.as_ref()).map(|v| v.span())
}

/// A rigid body's inertia (ixx, iyy, izz, ixy, ixz, iyz about its centre of mass): finite, its
/// principal moments not negative, and each at most the sum of the other two.
fn inertia_problem(v: &[f64; 6]) -> Option<String> {
    if !v.iter().all(|x| x.is_finite()) {
        return Some("must be 6 finite numbers (ixx, iyy, izz, ixy, ixz, iyz)".into());
    }
    let [xx, yy, zz, xy, xz, yz] = *v;
    let principal = Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz).symmetric_eigenvalues();
    let (p, tolerance) = (principal, 1e-12);
    if p.iter().any(|&m| m < -tolerance) {
        return Some(format!(
            "is not a body's inertia: a principal moment is negative ({:.3e}, {:.3e}, {:.3e} kg m^2)",
            p[0], p[1], p[2]
        ));
    }
    for k in 0..3 {
        if p[k] > p[(k + 1) % 3] + p[(k + 2) % 3] + tolerance {
            return Some(format!(
                "is not a body's inertia: principal moment {:.3e} exceeds the sum of the other two",
                p[k]
            ));
        }
    }
    None
}
