//! Per-cycle log rows of the three services, written by each process's [`CsvLog`] thread and
//! merged by the launcher into `run.csv` / `timing.csv`. One definition of each layout, used
//! by the writer and the reader, so the columns cannot drift apart.
//!
//! Floats are written in their shortest round-trip form, so the launcher parses back exactly
//! the bits each process computed (what makes lockstep runs byte-identical to the in-process
//! simulator). Formatting is most of what the writer threads cost, so floats go through
//! `zmij` (about 26 ns per f64 on this machine, `ryu` 57 ns, `core::fmt` several times more;
//! the digits are ryu's, a positive exponent is written `e+21`) and integers through `itoa`.
//!
//! [`CsvLog`]: crate::CsvLog

use std::fmt::Write as _;
use std::path::Path;

use shared_types::MAX_LINKS;

/// Appends `,{p}{i}` for each prefix p, links i = 1..=n.
fn push_columns(h: &mut String, prefixes: &[&str], n: usize) {
    for p in prefixes {
        for i in 1..=n {
            let _ = write!(h, ",{p}{i}");
        }
    }
}

/// Appends `,{v}` for each value, in its shortest round-trip form.
fn push_values<'a>(out: &mut String, values: impl Iterator<Item = &'a f64>) {
    let mut buf = zmij::Buffer::new();
    for &v in values {
        out.push(',');
        out.push_str(buf.format(v));
    }
}

/// Appends `,{v}` for each integer.
fn push_ints<I: itoa::Integer>(out: &mut String, values: impl IntoIterator<Item = I>) {
    let mut buf = itoa::Buffer::new();
    for v in values {
        out.push(',');
        out.push_str(buf.format(v));
    }
}

/// Driver row for cycle k: the true state at t_k and what was applied over [t_k, t_k+1).
#[derive(Debug, Clone, Copy)]
pub struct DriverRow {
    /// Links n.
    pub n: u32,
    /// Cycle / sensor sequence number k.
    pub seq: u64,
    /// t_k [s].
    pub t: f64,
    /// True state x(t_k) = [q_L; q_a; q̇_L; q̇_a] (4n).
    pub x: [f64; 4 * MAX_LINKS],
    /// Applied disturbance f_dis(t_k) (2n) [N m].
    pub f: [f64; 2 * MAX_LINKS],
    /// Torque applied over [t_k, t_k+1) (n) [N m].
    pub u: [f64; MAX_LINKS],
    /// Sequence number of the command that produced `u` (u64::MAX: none / safe state).
    pub cmd_seq: u64,
    /// `FLAG_*` bits below.
    pub flags: u32,
    /// Hop latencies [ns]: driver→estimator, estimator→controller, controller→driver, loop.
    pub latency_ns: [u64; 4],
    /// Controller compute time [ns] (from the command).
    pub ctl_compute_ns: u64,
}

impl DriverRow {
    /// The command for this cycle missed its deadline (the previous torque was held).
    pub const FLAG_DEADLINE_MISS: u32 = 1 << 0;
    /// The driver was in its safe state over this cycle.
    pub const FLAG_SAFE_STATE: u32 = 1 << 1;
    /// The command was rejected (NaN/inf or beyond a limit) or clamped.
    pub const FLAG_REJECTED: u32 = 1 << 2;
    /// The tick started over a quarter period late: the host did not run the driver in time.
    pub const FLAG_HOST_LATE: u32 = 1 << 3;
    /// A re-arm command took the arm out of its safe state at this tick.
    pub const FLAG_REARMED: u32 = 1 << 4;

    /// A zeroed row.
    pub fn zeroed(n: usize) -> Self {
        Self {
            n: n as u32,
            seq: 0,
            t: 0.0,
            x: [0.0; 4 * MAX_LINKS],
            f: [0.0; 2 * MAX_LINKS],
            u: [0.0; MAX_LINKS],
            cmd_seq: u64::MAX,
            flags: 0,
            latency_ns: [0; 4],
            ctl_compute_ns: 0,
        }
    }

    /// Header line for n links.
    pub fn header(n: usize) -> String {
        let mut h = String::from("seq,t");
        push_columns(&mut h, &["qL", "qa", "dqL", "dqa", "f_L", "f_a", "u"], n);
        h.push_str(",cmd_seq,flags,lat_pe_ns,lat_ec_ns,lat_cp_ns,loop_ns,ctl_compute_ns");
        h
    }

    /// Appends this row (no newline).
    pub fn format(r: &Self, out: &mut String) {
        let n = r.n as usize;
        out.push_str(itoa::Buffer::new().format(r.seq));
        push_values(
            out,
            std::iter::once(&r.t)
                .chain(&r.x[..4 * n])
                .chain(&r.f[..2 * n])
                .chain(&r.u[..n]),
        );
        let cmd = if r.cmd_seq == u64::MAX {
            -1i64
        } else {
            r.cmd_seq as i64
        };
        push_ints(out, [cmd, i64::from(r.flags)]);
        push_ints(out, r.latency_ns);
        push_ints(out, [r.ctl_compute_ns]);
    }
}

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
    /// Compute time of the controller step [ns].
    pub compute_ns: u64,
}

impl ControllerRow {
    /// Header line for n links.
    pub fn header(n: usize) -> String {
        let mut h = String::from("seq");
        push_columns(&mut h, &["u", "u_c"], n);
        h.push_str(",compute_ns");
        h
    }

    /// Appends this row (no newline).
    pub fn format(r: &Self, out: &mut String) {
        let n = r.n as usize;
        out.push_str(itoa::Buffer::new().format(r.seq));
        push_values(out, r.u[..n].iter().chain(&r.u_c[..n]));
        push_ints(out, [r.compute_ns]);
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

/// Reads a log written by one of the rows above: the header's column names and the rows as
/// numbers (integers parse as f64 exactly below 2^53; `seq` is always below that).
pub fn read_log(path: &Path) -> std::io::Result<(Vec<String>, Vec<Vec<f64>>)> {
    let text = std::fs::read_to_string(path)?;
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(str::to_owned)
        .collect();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let row: Result<Vec<f64>, _> = line.split(',').map(str::parse::<f64>).collect();
        match row {
            Ok(r) if r.len() == header.len() => rows.push(r),
            // A process killed mid-write leaves at most one torn last line: skip it, say so.
            _ => {
                tracing::warn!(path = %path.display(), line = i + 2, "skipping malformed log line")
            }
        }
    }
    Ok((header, rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn driver_row_round_trips_bit_exactly() {
        let mut r = DriverRow::zeroed(2);
        r.seq = 7;
        r.t = 0.007;
        r.x[..8].copy_from_slice(&[
            1.5,
            -0.1,
            1.0 / 3.0,
            2e-300,
            0.0,
            -0.0,
            1e10,
            f64::MIN_POSITIVE,
        ]);
        r.u[1] = -20.123456789012345;
        r.cmd_seq = 6;
        let mut s = DriverRow::header(2);
        s.push('\n');
        DriverRow::format(&r, &mut s);
        let dir = std::env::temp_dir().join(format!("arm-records-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("driver.csv");
        std::fs::write(&p, &s).unwrap();
        let (h, rows) = read_log(&p).unwrap();
        assert_eq!(h.len(), rows[0].len());
        assert_eq!(rows[0][0], 7.0);
        for i in 0..8 {
            assert_eq!(rows[0][2 + i].to_bits(), r.x[i].to_bits(), "column {i}");
        }
        assert_eq!(rows[0][2 + 8 + 4 + 1].to_bits(), r.u[1].to_bits());
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn rows_spell_integers_and_non_finite_values_the_way_the_reader_parses_them() {
        let mut r = DriverRow::zeroed(1);
        r.seq = 12;
        r.t = 0.5;
        r.x[..4].copy_from_slice(&[f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -2.0]);
        r.flags = DriverRow::FLAG_SAFE_STATE;
        r.latency_ns = [1, 22, 333, 4444];
        r.ctl_compute_ns = 55;
        let mut s = String::new();
        DriverRow::format(&r, &mut s);
        // cmd_seq u64::MAX (no command) is written as -1.
        assert_eq!(
            s,
            "12,0.5,NaN,inf,-inf,-2.0,0.0,0.0,0.0,-1,2,1,22,333,4444,55"
        );
        let parsed: Vec<f64> = s.split(',').map(|v| v.parse().unwrap()).collect();
        assert!(parsed[2].is_nan());
        assert_eq!(parsed[3], f64::INFINITY);
        assert_eq!(parsed[4], f64::NEG_INFINITY);
        assert_eq!(parsed.len(), DriverRow::header(1).split(',').count());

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
