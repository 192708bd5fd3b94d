use thiserror::Error;

/// A configuration value that would make the loop unsafe or undefined; names the field.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    #[error("{field} must be finite and > 0, got {value}")]
    NotPositive { field: &'static str, value: f64 },
    #[error("{field} must be in (0, 1], got {value}")]
    NotAFraction { field: &'static str, value: f64 },
    #[error("workspace box axis {axis}: min {min_m} m must be finite and below max {max_m} m")]
    InvalidWorkspaceBox { axis: char, min_m: f64, max_m: f64 },
    #[error("{field} must be finite")]
    NotFinite { field: &'static str },
}

/// Why an incoming stamped target was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum TargetRejected {
    /// A NaN/inf pose or gain, or a quaternion that is not a unit one.
    #[error("target has a non-finite pose or gain, or a non-unit quaternion")]
    NonFinite,
    #[error("target stamp {stamp_ns} ns is not newer than the newest held ({newest_ns} ns)")]
    NotNewer { stamp_ns: u64, newest_ns: u64 },
    #[error(
        "target stamp {stamp_ns} ns is more than {max_lead_ns} ns ahead of the controller's clock ({now_ns} ns)"
    )]
    FromTheFuture {
        stamp_ns: u64,
        now_ns: u64,
        max_lead_ns: u64,
    },
}

pub(crate) fn check_positive(field: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::NotPositive { field, value })
    }
}

pub(crate) fn check_fraction(field: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 && value <= 1.0 {
        Ok(())
    } else {
        Err(ConfigError::NotAFraction { field, value })
    }
}
