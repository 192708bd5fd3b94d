//! A 7-joint arm reduced to decoupled damped inertias: enough to close a torque loop over the
//! wire, not a dynamics model (no gravity, since the real robot compensates it too).

/// Panda joint limits (rad), from the datasheet; the simulated joints stop there.
pub const PANDA_Q_MIN: [f64; 7] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
pub const PANDA_Q_MAX: [f64; 7] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];

#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedArmParams {
    /// Effective inertia per joint (kg m^2).
    pub inertia: [f64; 7],
    /// Viscous damping per joint (N m s / rad).
    pub damping: [f64; 7],
}

impl Default for SimulatedArmParams {
    fn default() -> Self {
        Self {
            inertia: [0.6, 0.6, 0.4, 0.4, 0.1, 0.1, 0.05],
            damping: [0.5, 0.5, 0.4, 0.4, 0.1, 0.1, 0.05],
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedArm {
    pub params: SimulatedArmParams,
    pub q: [f64; 7],
    pub dq: [f64; 7],
}

impl SimulatedArm {
    pub fn new(params: SimulatedArmParams, q: [f64; 7]) -> Self {
        Self {
            params,
            q,
            dq: [0.0; 7],
        }
    }

    /// One semi-implicit Euler step: dq += (tau - d dq) / I dt, then q += dq dt, stopping at limits.
    pub fn step(&mut self, tau: &[f64; 7], dt: f64) {
        for j in 0..7 {
            let ddq = (tau[j] - self.params.damping[j] * self.dq[j]) / self.params.inertia[j];
            self.dq[j] += ddq * dt;
            self.q[j] += self.dq[j] * dt;
            if self.q[j] < PANDA_Q_MIN[j] || self.q[j] > PANDA_Q_MAX[j] {
                self.q[j] = self.q[j].clamp(PANDA_Q_MIN[j], PANDA_Q_MAX[j]);
                self.dq[j] = 0.0;
            }
        }
    }
}
