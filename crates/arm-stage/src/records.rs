//! The stages' per-cycle log rows ([`EstimatorRow`], [`ControllerRow`]), written by the
//! stage's [`CsvLog`] thread and merged by the launcher into `run.csv` / `timing.csv`. One
//! definition of each layout, used by the writer and the reader, so the columns cannot drift
//! apart. The cells are [`arm_ipc::csv_row`]'s.
//!
//! [`CsvLog`]: arm_ipc::CsvLog

use arm_ipc::csv_row::{push_columns, push_ints, push_values};
use shared_types::MAX_LINKS;

/// A stage's per-cycle log row ([`EstimatorRow`], [`ControllerRow`]): what
/// [`crate::stage`] needs to log it without knowing its columns.
pub trait StageRow: Copy + Send + 'static {
    /// Header line for n links.
    fn header(n: usize) -> String;
    /// Appends the row (no newline).
    fn format(r: &Self, out: &mut String);
    /// Sets the compute time of the step, which the stage loop measures around
    /// [`crate::stage::Stage::step`] (the step itself returns the row with 0).
    fn set_compute_ns(&mut self, ns: u64);
}

/// Estimator row for cycle k.
#[derive(Debug, Clone, Copy)]
pub struct EstimatorRow {
    /// Links n.
    pub n: u32,
    /// Sensor sequence number answered.
    pub seq: u64,
    /// Estimated speeds [q̇_L; q̇_a] (2n) [rad/s].
    pub dq_hat: [f64; 2 * MAX_LINKS],
    /// NDO estimate [f̂_1; f̂_2] (2n) [N m].
    pub f_hat: [f64; 2 * MAX_LINKS],
    /// Compute time of the estimator step [ns].
    pub compute_ns: u64,
    /// 1 when the input was invalid and the last estimate was held.
    pub invalid: u32,
}

impl EstimatorRow {
    /// Header line for n links.
    pub fn header(n: usize) -> String {
        let mut h = String::from("seq");
        push_columns(&mut h, &["dqL_hat", "dqa_hat", "fhat_L", "fhat_a"], n);
        h.push_str(",compute_ns,invalid");
        h
    }

    /// Appends this row (no newline).
    pub fn format(r: &Self, out: &mut String) {
        let n = r.n as usize;
        out.push_str(itoa::Buffer::new().format(r.seq));
        push_values(out, r.dq_hat[..2 * n].iter().chain(&r.f_hat[..2 * n]));
        push_ints(out, [r.compute_ns, u64::from(r.invalid)]);
    }
}

impl StageRow for EstimatorRow {
    fn header(n: usize) -> String {
        EstimatorRow::header(n)
    }
    fn format(r: &Self, out: &mut String) {
        EstimatorRow::format(r, out)
    }
    fn set_compute_ns(&mut self, ns: u64) {
        self.compute_ns = ns;
    }
}

/// Controller row for cycle k.
#[derive(Debug, Clone, Copy)]
pub struct ControllerRow {
    /// Links n.
    pub n: u32,
    /// Sensor sequence number answered.
    pub seq: u64,
    /// Commanded torque u (n) [N m].
    pub u: [f64; MAX_LINKS],
    /// LQR part u_c (n) [N m].
    pub u_c: [f64; MAX_LINKS],
    /// Link reference q_d it tracked (n) [rad]: the set point without motion.
    pub qd: [f64; MAX_LINKS],
    /// Compute time of the controller step [ns].
    pub compute_ns: u64,
}

impl ControllerRow {
    /// Header line for n links.
    pub fn header(n: usize) -> String {
        let mut h = String::from("seq");
        push_columns(&mut h, &["u", "u_c"], n);
        h.push_str(",compute_ns");
        push_columns(&mut h, &["qd"], n);
        h
    }

    /// Appends this row (no newline).
    pub fn format(r: &Self, out: &mut String) {
        let n = r.n as usize;
        out.push_str(itoa::Buffer::new().format(r.seq));
        push_values(out, r.u[..n].iter().chain(&r.u_c[..n]));
        push_ints(out, [r.compute_ns]);
        push_values(out, r.qd[..n].iter());
    }
}

impl StageRow for ControllerRow {
    fn header(n: usize) -> String {
        ControllerRow::header(n)
    }
    fn format(r: &Self, out: &mut String) {
        ControllerRow::format(r, out)
    }
    fn set_compute_ns(&mut self, ns: u64) {
        self.compute_ns = ns;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_estimator_row_spells_its_cells_the_way_the_reader_parses_them() {
        let e = EstimatorRow {
            n: 1,
            seq: 3,
            dq_hat: [0.25; 2 * MAX_LINKS],
            f_hat: [-1e-20; 2 * MAX_LINKS],
            compute_ns: 9,
            invalid: 1,
        };
        let mut s = String::new();
        EstimatorRow::format(&e, &mut s);
        assert_eq!(s, "3,0.25,0.25,-1e-20,-1e-20,9,1");
    }
}
