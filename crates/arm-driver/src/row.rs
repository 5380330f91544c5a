//! The driver's per-cycle log row ([`DriverRow`], `driver.csv`), written by the driver's
//! [`CsvLog`] thread and merged by the launcher into `run.csv` / `timing.csv`; the cells are
//! [`arm_ipc::csv_row`]'s.
//!
//! [`CsvLog`]: arm_ipc::CsvLog

use arm_ipc::csv_row::{push_columns, push_ints, push_values};
use shared_types::MAX_LINKS;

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

#[cfg(test)]
mod tests {
    use super::*;
    use arm_ipc::csv_row::read_log;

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
        let dir = std::env::temp_dir().join(format!("arm-driver-row-{}", std::process::id()));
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
    }
}
