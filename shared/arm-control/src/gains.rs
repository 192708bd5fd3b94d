/// Impedance gains, as carried by `arm/target` and filtered by the controller.
///
/// Units: translational stiffness N/m, damping N s/m; rotational stiffness Nm/rad, damping
/// Nm s/rad; nullspace stiffness Nm/rad (its damping is always `2 sqrt(k)`, as in SERL).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImpedanceGains {
    pub translational_stiffness: f64,
    pub translational_damping: f64,
    pub rotational_stiffness: f64,
    pub rotational_damping: f64,
    pub nullspace_stiffness: f64,
}

impl ImpedanceGains {
    /// docs/architecture.md section 6 (SERL's dynamic-reconfigure defaults).
    pub const DEFAULT: Self = Self {
        translational_stiffness: 2000.0,
        translational_damping: 89.0,
        rotational_stiffness: 150.0,
        rotational_damping: 7.0,
        nullspace_stiffness: 0.2,
    };

    /// Upper ends of SERL's dynamic-reconfigure ranges; a target asking for more is clamped.
    pub const MAX: Self = Self {
        translational_stiffness: 6000.0,
        translational_damping: 400.0,
        rotational_stiffness: 300.0,
        rotational_damping: 30.0,
        nullspace_stiffness: 100.0,
    };

    pub fn is_finite(&self) -> bool {
        self.as_array().iter().all(|v| v.is_finite())
    }

    /// Each gain clamped into [0, MAX]; returns whether anything changed.
    pub fn clamp_to_valid_range(&mut self) -> bool {
        let max = Self::MAX.as_array();
        let mut values = self.as_array();
        let mut changed = false;
        for (value, max) in values.iter_mut().zip(max) {
            let clamped = value.clamp(0.0, max);
            changed |= clamped != *value;
            *value = clamped;
        }
        *self = Self::from_array(values);
        changed
    }

    /// First-order low-pass step: `self += factor (target - self)`.
    pub fn filter_toward(&mut self, target: &Self, factor: f64) {
        let mut values = self.as_array();
        for (value, target) in values.iter_mut().zip(target.as_array()) {
            *value += factor * (target - *value);
        }
        *self = Self::from_array(values);
    }

    fn as_array(&self) -> [f64; 5] {
        [
            self.translational_stiffness,
            self.translational_damping,
            self.rotational_stiffness,
            self.rotational_damping,
            self.nullspace_stiffness,
        ]
    }

    fn from_array(v: [f64; 5]) -> Self {
        Self {
            translational_stiffness: v[0],
            translational_damping: v[1],
            rotational_stiffness: v[2],
            rotational_damping: v[3],
            nullspace_stiffness: v[4],
        }
    }
}

impl Default for ImpedanceGains {
    fn default() -> Self {
        Self::DEFAULT
    }
}
