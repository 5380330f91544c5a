//! One row of a run: what the plant, the estimator and the controller knew at cycle k.
//!
//! The in-process simulator and the multi-process launcher both produce a `Vec<CycleRecord>`,
//! and one writer turns it into `run.csv`, so equal numbers give equal bytes.

use shared_types::MAX_LINKS;

/// Everything logged for control cycle k (sample time t_k = k / rate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRecord {
    /// Sequence number of the sensor sample (= k).
    pub seq: u64,
    /// Simulation time t_k [s].
    pub t: f64,
    /// Link angles q_L(t_k) [rad] as measured (the encoders of `[plant.sensors]`; exact when
    /// they are off).
    pub q_l: [f64; MAX_LINKS],
    /// Motor angles q_a(t_k) [rad], joint side, as measured.
    pub q_a: [f64; MAX_LINKS],
    /// Estimated link speeds [rad/s].
    pub dq_l_hat: [f64; MAX_LINKS],
    /// Estimated motor speeds [rad/s].
    pub dq_a_hat: [f64; MAX_LINKS],
    /// Applied link disturbance f_dis,1(t_k) [N m].
    pub f_l: [f64; MAX_LINKS],
    /// Applied motor disturbance f_dis,2(t_k) [N m].
    pub f_a: [f64; MAX_LINKS],
    /// NDO estimate of f_dis,1 [N m].
    pub fhat_l: [f64; MAX_LINKS],
    /// NDO estimate of f_dis,2 [N m].
    pub fhat_a: [f64; MAX_LINKS],
    /// Torque applied over [t_k, t_k+1) [N m], eq. (1) units.
    pub u: [f64; MAX_LINKS],
    /// True link speeds [rad/s].
    pub dq_l: [f64; MAX_LINKS],
    /// True motor speeds [rad/s].
    pub dq_a: [f64; MAX_LINKS],
    /// Link reference q_d(t_k) [rad] the controller tracked (runs with `[motion]`).
    pub qd: [f64; MAX_LINKS],
}

impl Default for CycleRecord {
    fn default() -> Self {
        let z = [0.0; MAX_LINKS];
        Self {
            seq: 0,
            t: 0.0,
            q_l: z,
            q_a: z,
            dq_l_hat: z,
            dq_a_hat: z,
            f_l: z,
            f_a: z,
            fhat_l: z,
            fhat_a: z,
            u: z,
            dq_l: z,
            dq_a: z,
            qd: z,
        }
    }
}

/// Results of one run, ready for `run.csv` and `summary.json`.
#[derive(Debug, Clone)]
pub struct RunRecord {
    /// Number of links n.
    pub n: usize,
    /// Loop rate [Hz].
    pub rate_hz: f64,
    /// Whether NDO compensation was on.
    pub ndo: bool,
    /// Whether the run tracked a motion reference (`run.csv` then has `qd` columns).
    pub reference: bool,
    /// One record per cycle.
    pub records: Vec<CycleRecord>,
}

impl RunRecord {
    /// Per link: max |q_L,i − setpoint_i| over the last `window_s` seconds [rad] (`setpoint`:
    /// n link angles); NaN when any sample in the window is not finite (a diverged run).
    pub fn steady_state_error(&self, window_s: f64, setpoint: &[f64]) -> Vec<f64> {
        assert_eq!(setpoint.len(), self.n, "one setpoint per link");
        let t_end = self.records.last().map_or(0.0, |r| r.t);
        let mut out = vec![0.0f64; self.n];
        for r in self.records.iter().filter(|r| r.t >= t_end - window_s) {
            for ((o, q), sp) in out.iter_mut().zip(&r.q_l[..self.n]).zip(setpoint) {
                // f64::max drops a NaN; a diverged run must not read as zero error.
                *o = if q.is_finite() && !o.is_nan() {
                    o.max((q - sp).abs())
                } else {
                    f64::NAN
                };
            }
        }
        out
    }

    /// Per link: RMS and largest |q_L − q_d| [rad] over `t0 <= t <= t1` (NaN when a sample
    /// there is not finite).
    pub fn tracking_error(&self, t0: f64, t1: f64) -> (Vec<f64>, Vec<f64>) {
        let n = self.n;
        let (mut sq, mut max, mut count) = (vec![0.0f64; n], vec![0.0f64; n], 0usize);
        for r in self.records.iter().filter(|r| r.t >= t0 && r.t <= t1) {
            for i in 0..n {
                let e = (r.q_l[i] - r.qd[i]).abs();
                if e.is_finite() && !max[i].is_nan() {
                    max[i] = max[i].max(e);
                    sq[i] += e * e;
                } else {
                    max[i] = f64::NAN;
                    sq[i] = f64::NAN;
                }
            }
            count += 1;
        }
        let rms = sq
            .iter()
            .map(|s| (s / count.max(1) as f64).sqrt())
            .collect();
        (rms, max)
    }

    /// Per channel (links then motors): RMS of f - f_hat over the last `window_s` seconds.
    pub fn ndo_rms_error(&self, window_s: f64) -> Vec<f64> {
        let n = self.n;
        let t_end = self.records.last().map_or(0.0, |r| r.t);
        let mut sum = vec![0.0f64; 2 * n];
        let mut count = 0usize;
        for r in self.records.iter().filter(|r| r.t >= t_end - window_s) {
            for i in 0..n {
                sum[i] += (r.f_l[i] - r.fhat_l[i]).powi(2);
                sum[n + i] += (r.f_a[i] - r.fhat_a[i]).powi(2);
            }
            count += 1;
        }
        sum.iter()
            .map(|s| (s / count.max(1) as f64).sqrt())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Cycles at t = 0, 1, ..., 9 s with q_L = (0.2 + (−1)^k · a_k, −0.1): link 1 oscillates
    /// about 0.2 with amplitude a_k = 0.01 k, link 2 sits at −0.1.
    fn run() -> RunRecord {
        let records = (0..10)
            .map(|k| {
                let mut r = CycleRecord {
                    seq: k,
                    t: k as f64,
                    ..CycleRecord::default()
                };
                let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
                r.q_l[0] = 0.2 + sign * 0.01 * k as f64;
                r.q_l[1] = -0.1;
                r
            })
            .collect();
        RunRecord {
            n: 2,
            rate_hz: 1.0,
            ndo: true,
            reference: false,
            records,
        }
    }

    #[test]
    fn the_steady_state_error_is_taken_from_the_setpoint_over_the_window() {
        let r = run();
        // Window 3 s: t = 6..9, the largest amplitude is cycle 9's 0.09.
        let e = r.steady_state_error(3.0, &[0.2, -0.1]);
        assert!((e[0] - 0.09).abs() < 1e-12, "{e:?}");
        assert_eq!(e[1], 0.0);
        // About zero instead: |q_L| itself, largest at cycle 8 (0.28).
        let e0 = r.steady_state_error(3.0, &[0.0, 0.0]);
        assert!((e0[0] - 0.28).abs() < 1e-12, "{e0:?}");
        assert!((e0[1] - 0.1).abs() < 1e-12, "{e0:?}");
    }

    #[test]
    fn a_non_finite_angle_in_the_window_makes_the_error_nan() {
        let mut r = run();
        r.records[8].q_l[1] = f64::NAN;
        let e = r.steady_state_error(3.0, &[0.2, -0.1]);
        assert!(!e[0].is_nan());
        assert!(e[1].is_nan());
        // Outside the window it does not count.
        assert!(!r.steady_state_error(0.5, &[0.2, -0.1])[1].is_nan());
    }
}
