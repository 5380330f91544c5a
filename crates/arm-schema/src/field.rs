//! [`FieldError`]: a config value that is not allowed, naming the field (shared by every
//! section's checks).

/// A config value that is not allowed, naming the field. `arm-control` maps it to its own
/// `ConfigError` variants of the same names and messages.
#[derive(Debug, Clone, PartialEq)]
pub enum FieldError {
    /// A number outside its allowed range.
    OutOfRange {
        /// Dotted path of the field, with index, e.g. `safety.torque_limit_nm[1]`.
        field: String,
        /// The offending value.
        value: f64,
        /// Human-readable allowed range.
        allowed: &'static str,
    },
    /// A per-link array whose length does not match `arm.n_links`.
    LengthMismatch {
        /// Field path.
        field: String,
        /// Length found.
        len: usize,
        /// `n_links`.
        n: usize,
        /// Length expected.
        expected: usize,
    },
    /// A value that is not one of the accepted forms.
    Invalid {
        /// Field path.
        field: String,
        /// The offending value, as written.
        value: String,
        /// What is accepted.
        expected: &'static str,
    },
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FieldError::OutOfRange {
                field,
                value,
                allowed,
            } => write!(f, "{field} = {value} is out of range: {allowed}"),
            FieldError::LengthMismatch {
                field,
                len,
                n,
                expected,
            } => write!(
                f,
                "{field} has {len} entries but arm.n_links = {n} needs {expected}"
            ),
            FieldError::Invalid {
                field,
                value,
                expected,
            } => write!(f, "{field} = {value:?} is invalid: expected {expected}"),
        }
    }
}

impl std::error::Error for FieldError {}
