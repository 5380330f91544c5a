//! Why a scenario was rejected ([`ConfigError`]): below [`config`](crate::config) and
//! [`disturbance`](crate::disturbance), which both validate parts of a scenario (re-exported
//! as `config::ConfigError`).

/// Why a scenario was rejected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {message}")]
    Io {
        /// Path given by the user.
        path: String,
        /// OS error text.
        message: String,
    },
    /// TOML syntax error, wrong type or unknown key (serde's message names the key).
    #[error("invalid config: {0}")]
    Parse(String),
    /// A number outside its allowed range.
    #[error("{field} = {value} is out of range: {allowed}")]
    OutOfRange {
        /// Dotted path of the field, with index, e.g. `arm.link_mass_kg[1]`.
        field: String,
        /// The offending value.
        value: f64,
        /// Human-readable allowed range.
        allowed: &'static str,
    },
    /// A per-link array whose length does not match `arm.n_links`.
    #[error("{field} has {len} entries but arm.n_links = {n} needs {expected}")]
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
    /// A weight matrix that is not (semi)definite as required.
    #[error("{field} must be {required}; its smallest eigenvalue is {min_eigenvalue}")]
    NotDefinite {
        /// Field path.
        field: String,
        /// "positive definite" or "positive semidefinite".
        required: &'static str,
        /// Smallest eigenvalue found.
        min_eigenvalue: f64,
    },
    /// A `[[motion.goal]]` that is not a goal (no waypoints, wrong lengths, times out of
    /// order).
    #[error("{0}")]
    Motion(String),
    /// A text field longer than allowed.
    #[error("{field} is {len} characters long; at most {max} are allowed")]
    TooLong {
        /// Field path.
        field: String,
        /// Its length [characters].
        len: usize,
        /// The most allowed.
        max: usize,
    },
}
