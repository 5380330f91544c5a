//! Design of the whole estimator/controller set from a scenario: linearisation, LQR gain,
//! observer gain and its discretisation, NDO gain bounds. Runs once at start-up (allocates).

use faer::Mat;

use crate::config::Scenario;

/// Why a design failed.
#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    /// Placeholder until the design is written.
    #[error("not implemented")]
    Todo,
}

/// The designed gains and bounds, shared by estimator, controller and reports.
#[derive(Debug, Clone)]
pub struct Design {
    /// LQR gain in the convention of eq. (48): rows = inputs (motor torque tau = u / N),
    /// columns = the 4n states of eq. (41); u_c = N (-K (x - x_op)).
    pub lqr_gain: Mat<f64>,
    /// Continuous observer gain G^T (4n x 2n) of eq. (49).
    pub observer_gain: Mat<f64>,
    /// NDO gain c.
    pub ndo_c: f64,
    /// Sufficient bound of the paper (eq. 32 for n = 2, eq. 36 otherwise).
    pub ndo_c_bound_paper: f64,
    /// Numerically tight bound (smallest c with P of eq. 30 positive definite).
    pub ndo_c_bound_tight: f64,
    /// Human-readable warnings (e.g. c below the paper's bound).
    pub warnings: Vec<String>,
}

impl Design {
    /// Designs everything for `s`.
    pub fn new(_s: &Scenario) -> Result<Self, DesignError> {
        Err(DesignError::Todo)
    }
}
