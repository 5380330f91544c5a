//! Nonlinear disturbance observer, eq. (17), (18), (20), (22): acceleration-free, one estimate
//! per link and per motor.
//!
//! `p(q̇) = c [A q̇_L; q̇_a]` (eq. 20), `L = c diag(A M⁻¹, J⁻¹)` (eq. 22),
//! `ψ' = −L ψ + L (r − p)` with `r = [K(q_L − q_a) + b + h; K(q_a − q_L) − u]` (eq. 17) and
//! `f̂ = ψ + p` (eq. 18). ψ starts so that f̂(0) = 0.
//!
//! Discretisation: backward (implicit) Euler over the loop period with q, q̇ and u taken at the
//! end of the step, which is unconditionally stable for every c (explicit Euler would need
//! dt·λ_max(L) < 2, i.e. an upper bound on c). For the link block,
//! `ψ⁺ = r_p + M d` with `(M + dt·c·A) d = ψ − r_p` and `r_p = r − p`; the motor block is diagonal.
//!
//! A state that went non-finite (a gain or an input so large that f̂ overflowed) is never kept:
//! the step that produced it resets the NDO to f̂ = 0 at the current speeds and counts it
//! ([`Ndo::resets`]), and a live change does not carry such a state over
//! ([`Ndo::take_state_from`]), so that a NaN cannot outlive its cause.

use crate::model::{lu_solve, ArmModel, SmallMat};
use shared_types::MAX_LINKS;

/// NDO state. `step` allocates nothing.
#[derive(Debug, Clone)]
pub struct Ndo {
    model: ArmModel,
    c: f64,
    dt: f64,
    psi: [f64; 2 * MAX_LINKS],
    started: bool,
    /// Scratch for M(q_L) and the implicit step's matrix: kept, not cleared per cycle, so a
    /// cycle touches only the n x n corner of each.
    m: SmallMat,
    lhs: SmallMat,
    /// Times the state went non-finite and was reset.
    resets: u64,
}

impl Ndo {
    /// NDO with gain `c` on the nominal `model`, updated every `dt` seconds.
    pub fn new(model: ArmModel, c: f64, dt: f64) -> Self {
        Self {
            model,
            c,
            dt,
            psi: [0.0; 2 * MAX_LINKS],
            started: false,
            m: [[0.0; MAX_LINKS]; MAX_LINKS],
            lhs: [[0.0; MAX_LINKS]; MAX_LINKS],
            resets: 0,
        }
    }

    /// Times the state went non-finite and was reset (carried over live changes).
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// Whether ψ holds only finite values.
    fn finite(&self) -> bool {
        self.psi[..2 * self.model.n()].iter().all(|v| v.is_finite())
    }

    /// The defined state after a non-finite one: f̂ = 0 at the speeds whose p(q̇) is `p`
    /// (ψ = −p), or, if p itself is not finite, a fresh start at the next update.
    fn reset(&mut self, p: &[f64; 2 * MAX_LINKS]) {
        let n = self.model.n();
        self.resets += 1;
        if p[..2 * n].iter().all(|v| v.is_finite()) {
            for i in 0..2 * n {
                self.psi[i] = -p[i];
            }
        } else {
            self.psi = [0.0; 2 * MAX_LINKS];
            self.started = false;
        }
    }

    /// p(q̇) of eq. (20) into `out[..2n]`.
    #[inline]
    fn p(&self, dq: &[f64], out: &mut [f64; 2 * MAX_LINKS]) {
        let n = self.model.n();
        let mut acc = 0.0;
        for i in 0..n {
            acc += dq[i];
            out[i] = self.c * acc;
            out[n + i] = self.c * dq[n + i];
        }
    }

    /// Takes over `old`'s estimate (a live change of c): f̂ = ψ + p(q̇) stays what it was at
    /// the last update's speeds `dq` (2n), so the estimate does not jump; only its dynamics
    /// change. Allocates nothing.
    ///
    /// A non-finite state is not taken over: the new NDO starts afresh (f̂ = 0 at its next
    /// update) and the reset is counted.
    pub fn take_state_from(&mut self, old: &Ndo, dq: &[f64]) {
        let n = self.model.n();
        self.resets = old.resets;
        if !old.finite() {
            self.resets += 1;
            self.started = false;
            self.psi = [0.0; 2 * MAX_LINKS];
            return;
        }
        self.started = old.started;
        self.psi = old.psi;
        if self.started {
            let (mut p_old, mut p_new) = ([0.0; 2 * MAX_LINKS], [0.0; 2 * MAX_LINKS]);
            old.p(dq, &mut p_old);
            self.p(dq, &mut p_new);
            for i in 0..2 * n {
                self.psi[i] += p_old[i] - p_new[i];
            }
            if !self.finite() {
                self.reset(&p_new);
            }
        }
    }

    /// One update with positions `q` = [q_L; q_a] (2n, measured), speeds `dq` = [q̇_L; q̇_a]
    /// (2n, from the state observer) and the torque `u` (n) applied over the last period.
    /// Writes f̂ = [f̂_1; f̂_2] (2n) into `f_hat`. The first call only initialises (f̂ = 0).
    #[inline]
    pub fn step(&mut self, q: &[f64], dq: &[f64], u: &[f64], f_hat: &mut [f64; 2 * MAX_LINKS]) {
        let n = self.model.n();
        let mut p = [0.0; 2 * MAX_LINKS];
        self.p(dq, &mut p);
        if !self.started {
            self.started = true;
            for i in 0..2 * n {
                self.psi[i] = -p[i];
            }
            f_hat[..2 * n].fill(0.0);
            return;
        }
        let (q_l, q_a) = q.split_at(n);
        let mut bh = [0.0; MAX_LINKS];
        let mut h = [0.0; MAX_LINKS];
        let m = &mut self.m;
        self.model.dynamics(q_l, &dq[..n], m, &mut bh, &mut h);
        let k = self.model.stiffness();
        let j = self.model.motor_inertia();
        let hc = self.dt * self.c;
        // Link block.
        let mut rp = [0.0; MAX_LINKS];
        let mut d = [0.0; MAX_LINKS];
        for i in 0..n {
            rp[i] = k[i] * (q_l[i] - q_a[i]) + bh[i] + h[i] - p[i];
            d[i] = self.psi[i] - rp[i];
        }
        let lhs = &mut self.lhs;
        for (r, (row, m_row)) in lhs.iter_mut().zip(m.iter()).enumerate().take(n) {
            row[..n].copy_from_slice(&m_row[..n]);
            // + dt·c·A, A lower-triangular ones (eq. 5)
            for v in row.iter_mut().take(r + 1) {
                *v += hc;
            }
        }
        lu_solve(n, lhs, &mut d);
        for i in 0..n {
            let md: f64 = (0..n).map(|c| m[i][c] * d[c]).sum();
            self.psi[i] = rp[i] + md;
        }
        for i in 0..n {
            let r = k[i] * (q_a[i] - q_l[i]) - u[i] - p[n + i];
            let g = hc / j[i];
            self.psi[n + i] = (self.psi[n + i] + g * r) / (1.0 + g);
        }
        for i in 0..2 * n {
            f_hat[i] = self.psi[i] + p[i];
        }
        if !(self.finite() && f_hat[..2 * n].iter().all(|v| v.is_finite())) {
            self.reset(&p);
            f_hat[..2 * n].fill(0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Scenario;

    #[test]
    fn a_new_gain_takes_over_the_estimate_without_a_jump() {
        let s = Scenario::paper_two_link();
        let model = ArmModel::new(&s.arm);
        let mut old = Ndo::new(model.clone(), 10.0, 1e-3);
        let (q, u) = ([0.3, -0.2, 0.31, -0.19], [1.5, -0.5]);
        let mut dq = [0.0; 4];
        let mut f = [0.0; 2 * MAX_LINKS];
        for k in 0..50 {
            dq = [0.4 + 0.01 * k as f64, -0.3, 0.5, -0.2 + 0.02 * k as f64];
            old.step(&q, &dq, &u, &mut f);
        }
        let mut new = Ndo::new(model, 30.0, 1e-3);
        new.take_state_from(&old, &dq);
        let mut p = [0.0; 2 * MAX_LINKS];
        new.p(&dq, &mut p);
        for i in 0..4 {
            let f_new = new.psi[i] + p[i];
            assert!((f_new - f[i]).abs() < 1e-12, "{i}: {f_new} vs {}", f[i]);
        }
        assert!(
            f.iter().any(|v| v.abs() > 0.1),
            "the estimate is not trivially 0"
        );
        assert_ne!(new.psi, old.psi, "ψ was re-expressed for the new c");
    }

    #[test]
    fn a_state_that_went_non_finite_is_reset_counted_and_never_carried_over() {
        let s = Scenario::paper_two_link();
        let model = ArmModel::new(&s.arm);
        // A gain so large that p(q̇) = c A q̇ overflows: f̂ would be inf − inf = NaN.
        let mut huge = Ndo::new(model.clone(), 1e308, 1e-3);
        let (q, u) = ([0.3, -0.2, 0.31, -0.19], [1.5, -0.5]);
        let dq = [2.0, -0.3, 0.5, -0.2];
        let mut f = [0.0; 2 * MAX_LINKS];
        for _ in 0..5 {
            huge.step(&q, &dq, &u, &mut f);
            assert!(f.iter().all(|v| v.is_finite()), "{f:?}");
        }
        assert!(huge.resets() >= 1, "{}", huge.resets());
        assert!(f[..4].iter().all(|v| *v == 0.0), "reset to f̂ = 0: {f:?}");
        // A state that is NaN (as an older build could leave it) is not taken over.
        let mut broken = huge.clone();
        broken.psi[0] = f64::NAN;
        broken.started = true;
        let before = broken.resets();
        let mut back = Ndo::new(model, 10.0, 1e-3);
        back.take_state_from(&broken, &dq);
        assert_eq!(back.resets(), before + 1);
        assert!(back.finite());
        for _ in 0..50 {
            back.step(&q, &dq, &u, &mut f);
        }
        assert!(f[..4].iter().all(|v| v.is_finite()), "{f:?}");
        assert!(
            f[..4].iter().any(|v| *v != 0.0),
            "the NDO estimates again: {f:?}"
        );
        assert_eq!(back.resets(), before + 1, "c = 10 needs no reset");
    }
}
