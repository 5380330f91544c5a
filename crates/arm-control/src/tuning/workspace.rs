//! The NDO's continuous error dynamics over the workspace.
//!
//! With `L = c diag(A_low M⁻¹, J⁻¹)` (eq. 22) the estimation error of a constant disturbance
//! obeys ė = −L e: the link block's rates are the eigenvalues of `c A_low M⁻¹(q)`, which depend
//! on the posture, the motor channels' are `c / J_i`. M depends on the relative angles
//! q_2..q_n only (q_1 rotates the whole arm), so the scan is over a grid of those; its slowest
//! eigenvalue is the worst-case convergence rate of the link estimates. (The eigenvalues are
//! real and positive in every arm tried: A_low M⁻¹ is similar to M̄⁻¹B⁻¹ with M̄ ≻ 0; the
//! largest imaginary part is reported anyway.)

use faer::linalg::solvers::Solve;
use faer::Mat;
use serde::{Deserialize, Serialize};

use super::{eig, Complex};
use crate::model::ArmModel;
use shared_types::MAX_LINKS;

/// Eigenvalues of `A_low M⁻¹(q_L)` (per unit c), sorted by real part.
pub fn link_error_eigenvalues(model: &ArmModel, q_l: &[f64]) -> Vec<Complex> {
    let n = model.n();
    let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
    model.mass_matrix(q_l, &mut m);
    let mm = Mat::<f64>::from_fn(n, n, |r, c| m[r][c]);
    let inv = mm.partial_piv_lu().solve(Mat::<f64>::identity(n, n));
    // (A_low X)_{r,c} = Σ_{i ≤ r} X_{i,c}: prefix sums down the columns.
    let mut am = inv.clone();
    for r in 1..n {
        for c in 0..n {
            am[(r, c)] += am[(r - 1, c)];
        }
    }
    eig(&am)
}

/// Points per relative angle of the workspace grid: 5° for n = 2, 10° for n = 3, 15° for
/// n = 4, then as many as keep the grid near 20 000 postures.
fn points_per_axis(n: usize) -> usize {
    match n {
        0 | 1 => 1,
        2 => 72,
        3 => 36,
        4 => 24,
        _ => (20_000f64.powf(1.0 / (n - 1) as f64).floor() as usize).max(3),
    }
}

/// Range of the NDO error-dynamics eigenvalues over the workspace at gain c.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NdoEigenRange {
    /// NDO gain the `link_*` figures are scaled by.
    pub c: f64,
    /// Smallest real part of the eigenvalues of A_low M⁻¹ over the grid (per unit c) [1/(kg m²)].
    pub per_unit_c_min_re: f64,
    /// Largest real part (per unit c).
    pub per_unit_c_max_re: f64,
    /// Slowest link rate, c · `per_unit_c_min_re` [rad/s].
    pub link_min_re: f64,
    /// Fastest link rate [rad/s].
    pub link_max_re: f64,
    /// Largest |imaginary part| [rad/s] (0 when all are real).
    pub link_max_abs_im: f64,
    /// Relative angles [q_1 = 0, q_2, …] where the slowest rate occurs [rad].
    pub q_at_min: Vec<f64>,
    /// Where the fastest rate occurs [rad].
    pub q_at_max: Vec<f64>,
    /// The link block's eigenvalues at the operating point [rad/s].
    pub at_operating_point: Vec<Complex>,
    /// Motor channels' rates c / J_i [rad/s].
    pub motor_rates: Vec<f64>,
    /// Grid points per relative angle over [−π, π).
    pub points_per_axis: usize,
    /// Postures evaluated.
    pub postures: usize,
}

/// Scans the workspace of `model` (nominal arm) at gain `c`; `q_op` is the operating point's
/// link angles (n).
pub fn ndo_error_eigenvalues(model: &ArmModel, c: f64, q_op: &[f64]) -> NdoEigenRange {
    let n = model.n();
    let per_axis = points_per_axis(n);
    let axes = n.saturating_sub(1);
    let postures = per_axis.pow(axes as u32);
    let step = std::f64::consts::TAU / per_axis as f64;
    let (mut lo, mut hi, mut im) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    let (mut q_lo, mut q_hi) = (vec![0.0; n], vec![0.0; n]);
    let mut q = vec![0.0; n];
    for idx in 0..postures {
        // Mixed-radix digits of idx are the grid indices of q_2..q_n.
        let mut rest = idx;
        for a in 0..axes {
            q[a + 1] = -std::f64::consts::PI + step * (rest % per_axis) as f64;
            rest /= per_axis;
        }
        for e in link_error_eigenvalues(model, &q) {
            if e.re < lo {
                lo = e.re;
                q_lo.copy_from_slice(&q);
            }
            if e.re > hi {
                hi = e.re;
                q_hi.copy_from_slice(&q);
            }
            im = im.max(e.im.abs());
        }
    }
    let at_op = link_error_eigenvalues(model, q_op)
        .into_iter()
        .map(|e| Complex {
            re: c * e.re,
            im: c * e.im,
        })
        .collect();
    NdoEigenRange {
        c,
        per_unit_c_min_re: lo,
        per_unit_c_max_re: hi,
        link_min_re: c * lo,
        link_max_re: c * hi,
        link_max_abs_im: c * im,
        q_at_min: q_lo,
        q_at_max: q_hi,
        at_operating_point: at_op,
        motor_rates: model.motor_inertia().iter().map(|j| c / j).collect(),
        points_per_axis: per_axis,
        postures,
    }
}
