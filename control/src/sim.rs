//! In-process closed-loop simulator: the reference every multi-process run is compared with.

use crate::config::Scenario;
use crate::design::DesignError;
use crate::record::RunRecord;

/// Runs the scenario with NDO compensation on or off.
pub fn simulate(_s: &Scenario, _ndo: bool) -> Result<RunRecord, DesignError> {
    Err(DesignError::Todo)
}
