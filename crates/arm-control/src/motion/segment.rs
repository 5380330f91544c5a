//! Snap-continuous reference segments.
//!
//! A flexible joint's motor reference is θ_d = q_d + K⁻¹(M q̈_d + b + h), and its torque
//! u_d = J θ̈_d + K(θ_d − q_d) needs q_d up to its 4th derivative (snap). So every segment
//! meets position, velocity, acceleration, jerk and snap at both ends: per joint a polynomial
//! of degree 9 (ten conditions, ten coefficients), and a path of them is C⁴, which makes the
//! feed-forward torque continuous. A 7th-order segment meets only up to jerk at its ends
//! (its rest-to-rest form starts with a snap step, so u_d steps), and a jerk-limited profile
//! (Ruckig) has impulsive snap; both would kick the springs at every segment change.
//!
//! Coefficients are kept in normalised time τ = (t − t0)/T ∈ [0, 1], so that long and short
//! segments are evaluated equally well.

use shared_types::MAX_LINKS;

/// Derivatives kept per joint: q, q̇, q̈, q⃛, q⁗.
pub const DERIVS: usize = 5;

/// One joint's reference at an instant: `[q, q̇, q̈, q⃛, q⁗]`.
pub type JointState = [f64; DERIVS];

/// Coefficients of a degree-9 polynomial.
const COEFS: usize = 10;

/// i! / (i − d)!: the factor of τ^(i−d) in the d-th derivative of τ^i (0 for d > i).
fn falling(i: usize, d: usize) -> f64 {
    if d > i {
        return 0.0;
    }
    ((i - d + 1)..=i).map(|k| k as f64).product()
}

/// One segment of all n joints over [t0, t0 + T].
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Start [s].
    pub t0: f64,
    /// Duration T [s], > 0.
    pub duration: f64,
    n: usize,
    /// Per joint: q(t0 + τ T) = Σ c_i τ^i.
    coef: [[f64; COEFS]; MAX_LINKS],
    /// Per joint and derivative d: c_i i!/(i − d)!, the coefficients of d^d q / dτ^d.
    dcoef: [[[f64; COEFS]; DERIVS]; MAX_LINKS],
    /// The end conditions as given: a path that stops here holds exactly these positions.
    end: [JointState; MAX_LINKS],
}

impl Segment {
    /// The segment from `start` at `t0` to `end` at `t0 + duration` (n joints each).
    pub fn new(t0: f64, duration: f64, start: &[JointState], end: &[JointState]) -> Self {
        let n = start.len();
        debug_assert_eq!(end.len(), n);
        debug_assert!(duration > 0.0);
        let mut coef = [[0.0; COEFS]; MAX_LINKS];
        // T^d, to move derivatives into normalised time.
        let tp: [f64; DERIVS] = std::array::from_fn(|d| duration.powi(d as i32));
        for j in 0..n {
            let c = &mut coef[j];
            for i in 0..DERIVS {
                c[i] = start[j][i] * tp[i] / falling(i, i);
            }
            // The end conditions on c_5..c_9: Σ_i c_i falling(i, d) = end_d T^d.
            let mut a = [[0.0; DERIVS]; DERIVS];
            let mut rhs = [0.0; DERIVS];
            for d in 0..DERIVS {
                let known: f64 = (0..DERIVS).map(|i| c[i] * falling(i, d)).sum();
                rhs[d] = end[j][d] * tp[d] - known;
                for k in 0..DERIVS {
                    a[d][k] = falling(DERIVS + k, d);
                }
            }
            solve5(&mut a, &mut rhs);
            c[DERIVS..].copy_from_slice(&rhs);
        }
        let mut dcoef = [[[0.0; COEFS]; DERIVS]; MAX_LINKS];
        for j in 0..n {
            for d in 0..DERIVS {
                for i in d..COEFS {
                    dcoef[j][d][i] = coef[j][i] * falling(i, d);
                }
            }
        }
        let mut ends = [[0.0; DERIVS]; MAX_LINKS];
        ends[..n].copy_from_slice(&end[..n]);
        Self {
            t0,
            duration,
            n,
            coef,
            dcoef,
            end: ends,
        }
    }

    /// The end conditions it was built with (n joints).
    pub fn end(&self) -> &[JointState] {
        &self.end[..self.n]
    }

    /// End time t0 + T [s].
    pub fn t1(&self) -> f64 {
        self.t0 + self.duration
    }

    /// Number of joints.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The joints' states at time `t` (the polynomial itself, also outside [t0, t1]).
    #[inline]
    pub fn eval(&self, t: f64, out: &mut [JointState]) {
        let tau = (t - self.t0) / self.duration;
        let inv = 1.0 / self.duration;
        for j in 0..self.n {
            let mut scale = 1.0;
            for d in 0..DERIVS {
                // Horner on the d-th derivative's coefficients.
                let c = &self.dcoef[j][d];
                let mut acc = 0.0;
                for i in (d..COEFS).rev() {
                    acc = acc * tau + c[i];
                }
                out[j][d] = acc * scale;
                scale *= inv;
            }
        }
    }

    /// Joint `j`'s derivative `d` (1..=3) at normalised time τ, for limit checks.
    pub fn derivative_at(&self, j: usize, d: usize, tau: f64) -> f64 {
        let c = &self.dcoef[j][d];
        let mut acc = 0.0;
        for i in (d..COEFS).rev() {
            acc = acc * tau + c[i];
        }
        acc / self.duration.powi(d as i32)
    }
}

/// Solves the 5 x 5 system `a x = rhs` in place (Gaussian elimination with partial
/// pivoting; the matrix is the constant Hermite block, well conditioned).
fn solve5(a: &mut [[f64; DERIVS]; DERIVS], rhs: &mut [f64; DERIVS]) {
    for col in 0..DERIVS {
        let piv = (col..DERIVS)
            .max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))
            .unwrap_or(col);
        a.swap(col, piv);
        rhs.swap(col, piv);
        for r in col + 1..DERIVS {
            let f = a[r][col] / a[col][col];
            for c in col..DERIVS {
                a[r][c] -= f * a[col][c];
            }
            rhs[r] -= f * rhs[col];
        }
    }
    for r in (0..DERIVS).rev() {
        let s: f64 = (r + 1..DERIVS).map(|c| a[r][c] * rhs[c]).sum();
        rhs[r] = (rhs[r] - s) / a[r][r];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(q: f64) -> JointState {
        [q, 0.0, 0.0, 0.0, 0.0]
    }

    #[test]
    fn rest_to_rest_is_the_closed_form_nonic() {
        // s(τ) = 126τ⁵ − 420τ⁶ + 540τ⁷ − 315τ⁸ + 70τ⁹, the unique degree-9 polynomial from
        // rest at 0 to rest at 1.
        let s = Segment::new(0.0, 1.0, &[at(0.0)], &[at(1.0)]);
        let want = [0.0, 0.0, 0.0, 0.0, 0.0, 126.0, -420.0, 540.0, -315.0, 70.0];
        for (i, w) in want.iter().enumerate() {
            assert!((s.coef[0][i] - w).abs() < 1e-9, "c{i} = {}", s.coef[0][i]);
        }
    }

    #[test]
    fn every_boundary_condition_is_met_to_rounding() {
        let start = [[0.3, -1.2, 4.0, -20.0, 90.0], [1.0, 0.5, 0.0, 3.0, -1.0]];
        let end = [[-0.7, 0.4, -2.5, 11.0, -60.0], [2.0, 0.0, 0.0, 0.0, 0.0]];
        for t in [0.01, 0.4, 3.0, 10.0] {
            let s = Segment::new(5.0, t, &start, &end);
            let mut got = [[0.0; DERIVS]; 2];
            for (time, want) in [(5.0, &start), (5.0 + t, &end)] {
                s.eval(time, &mut got);
                for j in 0..2 {
                    for d in 0..DERIVS {
                        let tol = 1e-9 * (1.0 + want[j][d].abs()) / t.min(1.0).powi(d as i32);
                        assert!(
                            (got[j][d] - want[j][d]).abs() < tol,
                            "T = {t}, joint {j}, derivative {d}: {} vs {}",
                            got[j][d],
                            want[j][d]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn derivatives_are_those_of_the_position_by_finite_differences() {
        let s = Segment::new(0.0, 2.0, &[[0.0, 0.3, 0.0, 0.0, 0.0]], &[at(1.0)]);
        let h = 1e-4;
        let mut m = [[0.0; DERIVS]];
        let mut c = [[0.0; DERIVS]];
        let mut p = [[0.0; DERIVS]];
        for t in [0.3, 1.0, 1.7] {
            s.eval(t - h, &mut m);
            s.eval(t, &mut c);
            s.eval(t + h, &mut p);
            for d in 1..DERIVS {
                let fd = (p[0][d - 1] - m[0][d - 1]) / (2.0 * h);
                assert!(
                    (fd - c[0][d]).abs() < 1e-5 * (1.0 + c[0][d].abs()),
                    "d{d} at {t}"
                );
                let tau = t / 2.0;
                if d <= 3 {
                    assert!(
                        (s.derivative_at(0, d, tau) - c[0][d]).abs()
                            < 1e-12 * (1.0 + c[0][d].abs())
                    );
                }
            }
        }
    }
}
