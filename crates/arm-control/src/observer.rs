//! Optimal state observer, eq. (49)-(51), in the general form
//! `x̂' = A x̂ + B_u u + Gᵀ (y − C x̂)` with the torque actually applied (it reduces to eq. (49)
//! when u = −K x̂; with NDO compensation in the loop eq. (49) as printed would be biased).
//! Optionally (`observer.use_disturbance_estimate`) the model also gets the NDO's estimate
//! through the disturbance input map, `+ E f̂`, which removes the observer's bias while a
//! disturbance acts.
//!
//! Discretised at the loop rate exactly for u held over the period and y linear between two
//! samples (see [`crate::design::discretize_observer`]): the discrete poles are exp(λ dt) of the
//! continuous ones (|λ| ≈ 270 rad/s, so λ dt ≈ 0.27 at 1 kHz), hence stable at any rate, and
//! the update uses the newest measurement y_k. Works in deviation coordinates about x_op.

use crate::design::Design;
use crate::MAX_STATES;
use shared_types::MAX_LINKS;

/// Discrete observer state and matrices. `step` allocates nothing.
#[derive(Debug, Clone)]
pub struct StateObserver {
    n: usize,
    w: Vec<f64>,
    cols: usize,
    f_cols: usize,
    x_op: [f64; MAX_STATES],
    u_op: [f64; MAX_LINKS],
    /// Deviation estimate x̂ − x_op.
    dx: [f64; MAX_STATES],
    /// Previous measurement deviation y_{k−1} − C x_op.
    dy_prev: [f64; 2 * MAX_LINKS],
    /// The update's input vector (scratch: its first `cols` entries are written every step).
    z: [f64; 11 * MAX_LINKS],
}

impl StateObserver {
    /// Observer from a design, starting at `x_hat0` (4n) when the first sample `y0` (2n) comes.
    pub fn new(d: &Design, x_hat0: &[f64]) -> Self {
        let n = d.n;
        let mut dx = [0.0; MAX_STATES];
        for i in 0..4 * n {
            dx[i] = x_hat0[i] - d.x_op[i];
        }
        Self {
            n,
            w: d.observer.w.clone(),
            cols: d.observer.cols,
            f_cols: d.observer.f_cols,
            x_op: d.x_op,
            u_op: d.u_op,
            dx,
            dy_prev: [0.0; 2 * MAX_LINKS],
            z: [0.0; 11 * MAX_LINKS],
        }
    }

    /// Records the first measurement y_0 without moving x̂ (x̂_0 is given by the scenario).
    pub fn start(&mut self, y0: &[f64]) {
        for i in 0..2 * self.n {
            self.dy_prev[i] = y0[i] - self.x_op[i];
        }
    }

    /// One update: x̂_k from x̂_{k−1}, the torque `u_prev` applied over [t_{k−1}, t_k), the
    /// measurements y_{k−1} (kept from the last call) and `y` = y_k, and the NDO estimate
    /// `f_prev` = f̂_{k−1} (2n; used only when the design feeds it in).
    #[inline]
    pub fn step(&mut self, y: &[f64], u_prev: &[f64], f_prev: &[f64]) {
        let n = self.n;
        let ns = 4 * n;
        // z = [δx̂; δu; δy_{k−1}; δy_k; f̂_{k−1}], laid out as the columns of w.
        let z = &mut self.z;
        z[..ns].copy_from_slice(&self.dx[..ns]);
        for i in 0..n {
            z[ns + i] = u_prev[i] - self.u_op[i];
        }
        let mut dy = [0.0; 2 * MAX_LINKS];
        for i in 0..2 * n {
            dy[i] = y[i] - self.x_op[i];
            z[ns + n + i] = self.dy_prev[i];
            z[ns + 3 * n + i] = dy[i];
        }
        z[ns + 5 * n..ns + 5 * n + self.f_cols].copy_from_slice(&f_prev[..self.f_cols]);
        let cols = self.cols;
        for (r, out) in self.dx[..ns].iter_mut().enumerate() {
            let row = &self.w[r * cols..(r + 1) * cols];
            let mut acc = 0.0;
            for (a, b) in row.iter().zip(&z[..cols]) {
                acc += a * b;
            }
            *out = acc;
        }
        self.dy_prev[..2 * n].copy_from_slice(&dy[..2 * n]);
    }

    /// Records the first measurement y_0 about the reference `x_ref` (4n) of its cycle
    /// (tracking: the deviation coordinates move with the reference).
    pub fn start_about(&mut self, y0: &[f64], x_ref: &[f64]) {
        for i in 0..2 * self.n {
            self.dy_prev[i] = y0[i] - x_ref[i];
        }
    }

    /// One update in deviation coordinates about a moving reference: as [`Self::step`], with
    /// x_op replaced by the reference state `x_ref` of cycle k, u_op by the reference torque
    /// `u_ref_prev` of cycle k − 1, and the matrix a blend of two design points:
    /// `(1 − alpha) w[0] z[0] + alpha w[1] z[1]`, where z differs between them only in the
    /// NDO estimate `f_prev[p]` (each point's disturbance input is exact at its own
    /// posture). `alpha = 0` uses `w[0]` alone.
    #[inline]
    pub fn step_about(
        &mut self,
        y: &[f64],
        u_prev: &[f64],
        f_prev: [&[f64]; 2],
        (x_ref, u_ref_prev): (&[f64], &[f64]),
        w: [&[f64]; 2],
        alpha: f64,
    ) {
        let n = self.n;
        let ns = 4 * n;
        let z = &mut self.z;
        z[..ns].copy_from_slice(&self.dx[..ns]);
        for i in 0..n {
            z[ns + i] = u_prev[i] - u_ref_prev[i];
        }
        let mut dy = [0.0; 2 * MAX_LINKS];
        for i in 0..2 * n {
            dy[i] = y[i] - x_ref[i];
            z[ns + n + i] = self.dy_prev[i];
            z[ns + 3 * n + i] = dy[i];
        }
        let cols = self.cols;
        let f0 = ns + 5 * n;
        let fc = self.f_cols;
        let mut out = [0.0; MAX_STATES];
        for (p, weight) in [(0, 1.0 - alpha), (1, alpha)] {
            if weight == 0.0 && p == 1 {
                break;
            }
            z[f0..f0 + fc].copy_from_slice(&f_prev[p][..fc]);
            for (r, o) in out[..ns].iter_mut().enumerate() {
                let row = &w[p][r * cols..(r + 1) * cols];
                let mut acc = 0.0;
                for (a, b) in row.iter().zip(&z[..cols]) {
                    acc += a * b;
                }
                *o = if p == 0 && alpha == 0.0 {
                    acc
                } else {
                    *o + weight * acc
                };
            }
        }
        self.dx[..ns].copy_from_slice(&out[..ns]);
        self.dy_prev[..2 * n].copy_from_slice(&dy[..2 * n]);
    }

    /// The estimate x̂_k = x_ref + δx̂ about the reference `x_ref` (4n) into `out`.
    #[inline]
    pub fn estimate_about(&self, x_ref: &[f64], out: &mut [f64; MAX_STATES]) {
        for i in 0..4 * self.n {
            out[i] = self.dx[i] + x_ref[i];
        }
    }

    /// Re-expresses the estimate and the last measurement about a new reference: the
    /// deviations were about `from` (4n), they are about `to` from now on (the same x̂).
    pub fn rebase(&mut self, from: &[f64], to: &[f64]) {
        for i in 0..4 * self.n {
            self.dx[i] += from[i] - to[i];
        }
        for i in 0..2 * self.n {
            self.dy_prev[i] += from[i] - to[i];
        }
    }

    /// Takes over `old`'s estimate (a live change swapped in a new design): the same x̂ and
    /// y_{k−1}, re-expressed about this design's operating point. Allocates nothing.
    pub fn take_state_from(&mut self, old: &StateObserver) {
        debug_assert_eq!(self.n, old.n);
        for i in 0..4 * self.n {
            self.dx[i] = old.dx[i] + old.x_op[i] - self.x_op[i];
        }
        for i in 0..2 * self.n {
            self.dy_prev[i] = old.dy_prev[i] + old.x_op[i] - self.x_op[i];
        }
    }

    /// Current estimate x̂_k (4n entries) written into `out`.
    #[inline]
    pub fn estimate(&self, out: &mut [f64; MAX_STATES]) {
        for i in 0..4 * self.n {
            out[i] = self.dx[i] + self.x_op[i];
        }
    }
}
