//! Lower bounds on the NDO gain c that make P of eq. (30) positive definite.
//!
//! With the link-side error e_L, eq. (30) reads dV/dt = −½ eᵀ P e with the link block
//! `P_L = 4c B̄⁻¹ + D = c·T₀ + D`, `T₀ = tridiag(−2, 4, −2)` and the symmetric, zero-diagonal
//! `D_rc = X^c_{r−c} · (q̇_{L,c+1} + … + q̇_{L,r}) · sin(q_{L,c+1} + … + q_{L,r})` (r > c).
//! For fixed (q, q̇), `P_L ≻ 0 ⇔ c > λ_max(−D, T₀)` (generalised eigenvalue). So:
//!
//! * [`paper_bound`] is the paper's sufficient condition: eq. (32) `c > ½|X¹₁ q̇_{L2,max}|` for
//!   n = 2, eq. (36) `c > n(n−1)/2 · max |X^j_i q̇_{L,max,…}|` for n ≥ 3 (0 for n = 1).
//! * [`tight_bound`] is `sup λ_max(−D, T₀)` over all angles and all speeds in the box
//!   |q̇_Li| ≤ q̇_max,i (Assumption 1 taken per link, as section 5 does). λ_max is convex in D and
//!   D is linear in q̇, so the speeds' supremum is at a box vertex; the angles are searched by
//!   multistart coordinate ascent from deterministic starts. For n = 2 this equals the closed
//!   form ½|X¹₁| q̇_{2,max} exactly; for larger n it is the best value found (a lower estimate
//!   of the exact supremum, refined until no coordinate move improves it).

use faer::{Mat, Side};

use crate::model::ArmModel;

/// The paper's sufficient bound: eq. (32) for n = 2, eq. (36) for n ≥ 3, 0 for n = 1.
///
/// `max_speed[i]` bounds |q̇_L,i+1| [rad/s].
pub fn paper_bound(model: &ArmModel, max_speed: &[f64]) -> f64 {
    let n = model.n();
    if n < 2 {
        return 0.0;
    }
    let mut worst = 0.0f64;
    for c in 1..n {
        for r in c + 1..=n {
            // q̇_{L,max,c+1..r}: speeds of links c+1..r (1-based) add up.
            let v: f64 = max_speed[c..r].iter().sum();
            worst = worst.max((model.x_coeff(r - c, c) * v).abs());
        }
    }
    if n == 2 {
        0.5 * worst
    } else {
        (n * (n - 1)) as f64 / 2.0 * worst
    }
}

/// Evaluates λ_max(−D, T₀) for given relative angle sums and speeds.
struct BoundProblem {
    n: usize,
    /// X^c_{r−c} for r > c (0-based r, c), zero elsewhere.
    x: Vec<f64>,
    /// L⁻¹ with T₀ = L Lᵀ.
    l_inv: Mat<f64>,
    max_speed: Vec<f64>,
}

impl BoundProblem {
    fn new(model: &ArmModel, max_speed: &[f64]) -> Self {
        let n = model.n();
        let mut x = vec![0.0; n * n];
        for c in 0..n {
            for r in c + 1..n {
                x[r * n + c] = model.x_coeff(r - c, c + 1);
            }
        }
        let t0 = Mat::<f64>::from_fn(n, n, |i, j| match i.abs_diff(j) {
            0 => 4.0,
            1 => -2.0,
            _ => 0.0,
        });
        // T₀ is SPD for every n (eigenvalues 4 − 4cos(kπ/(n+1)) > 0).
        let l_inv = match t0.llt(Side::Lower) {
            Ok(llt) => {
                let mut id = Mat::<f64>::identity(n, n);
                llt.L().solve_lower_triangular_in_place(id.as_mut());
                id
            }
            Err(_) => Mat::identity(n, n),
        };
        Self {
            n,
            x,
            l_inv,
            max_speed: max_speed.to_vec(),
        }
    }

    /// `phi[a]` = θ_a − θ_0 (absolute angle differences, phi[0] = 0), `sign[a]` = sign of q̇_La.
    fn eval(&self, phi: &[f64], sign: &[f64]) -> f64 {
        let n = self.n;
        let mut d = Mat::<f64>::zeros(n, n);
        for c in 0..n {
            let mut v = 0.0;
            for r in c + 1..n {
                v += sign[r] * self.max_speed[r];
                let val = self.x[r * n + c] * v * (phi[r] - phi[c]).sin();
                d[(r, c)] = -val;
                d[(c, r)] = -val;
            }
        }
        let s = &self.l_inv * &d * self.l_inv.transpose();
        match s.self_adjoint_eigenvalues(Side::Lower) {
            Ok(ev) => ev.last().copied().unwrap_or(0.0),
            Err(_) => f64::INFINITY,
        }
    }
}

/// Numerically tight bound: the smallest c for which P of eq. (30) is positive definite for
/// every angle and every speed with |q̇_Li| ≤ `max_speed[i]` (see the module docs).
pub fn tight_bound(model: &ArmModel, max_speed: &[f64]) -> f64 {
    let n = model.n();
    if n < 2 {
        return 0.0;
    }
    let prob = BoundProblem::new(model, max_speed);
    let mut best = 0.0f64;
    let quarter = std::f64::consts::FRAC_PI_2;
    // Deterministic starts: alternating and equal angle steps of ±π/2, and a spread of others;
    // a fixed linear-congruential sequence keeps the result reproducible without a RNG crate.
    let mut seed: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        seed = seed
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let starts = if n <= 4 { 48 } else { 24 };
    for s in 0..starts {
        let mut phi = vec![0.0; n];
        let mut sign = vec![1.0; n];
        for a in 1..n {
            phi[a] = match s {
                0 => a as f64 * quarter,
                1 => -(a as f64) * quarter,
                2 => (a % 2) as f64 * quarter,
                3 => -((a % 2) as f64) * quarter,
                _ => (next() * 2.0 - 1.0) * std::f64::consts::PI,
            };
            if s >= 4 && next() < 0.5 {
                sign[a] = -1.0;
            }
        }
        let mut val = prob.eval(&phi, &sign);
        // Coordinate ascent: angle steps shrinking from π/2, and sign flips.
        let mut step = quarter;
        while step > 1e-7 {
            let mut improved = false;
            for a in 1..n {
                for dir in [-1.0, 1.0] {
                    phi[a] += dir * step;
                    let v = prob.eval(&phi, &sign);
                    if v > val + 1e-14 {
                        val = v;
                        improved = true;
                    } else {
                        phi[a] -= dir * step;
                    }
                }
                sign[a] = -sign[a];
                let v = prob.eval(&phi, &sign);
                if v > val + 1e-14 {
                    val = v;
                    improved = true;
                } else {
                    sign[a] = -sign[a];
                }
            }
            if !improved {
                step *= 0.5;
            }
        }
        best = best.max(val);
    }
    best
}

/// Whether P of eq. (30) is positive definite for gain `c` at one (q_L, q̇_L).
pub fn p_is_positive_definite(model: &ArmModel, c: f64, q_l: &[f64], dq_l: &[f64]) -> bool {
    let n = model.n();
    let mut p = Mat::<f64>::zeros(n, n);
    for i in 0..n {
        p[(i, i)] = 4.0 * c;
        if i + 1 < n {
            p[(i + 1, i)] = -2.0 * c;
            p[(i, i + 1)] = -2.0 * c;
        }
    }
    for col in 0..n {
        let mut v = 0.0;
        let mut ang = 0.0;
        for r in col + 1..n {
            v += dq_l[r];
            ang += q_l[r];
            let d = model.x_coeff(r - col, col + 1) * v * ang.sin();
            p[(r, col)] += d;
            p[(col, r)] += d;
        }
    }
    p.llt(Side::Lower).is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Scenario;
    use crate::model::tests::random_arm;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn two_link_bounds_are_4_at_1_rad_s_as_in_eq_40() {
        let model = ArmModel::new(&Scenario::paper_two_link().arm);
        let paper = paper_bound(&model, &[1.0, 1.0]);
        let tight = tight_bound(&model, &[1.0, 1.0]);
        assert!((paper - 4.0).abs() < 1e-12, "paper bound {paper}");
        assert!((tight - 4.0).abs() < 1e-9, "tight bound {tight}");
    }

    #[test]
    fn tight_bound_is_the_edge_of_positive_definiteness() {
        // Just above the bound P ≻ 0 at random samples; just below, P fails somewhere
        // (at the maximiser the search found, q̇2 = ±1 and q2 = ±π/2 for two links).
        let model = ArmModel::new(&Scenario::paper_two_link().arm);
        let c = tight_bound(&model, &[1.0, 1.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..2000 {
            let q = [rng.gen_range(-3.2..3.2), rng.gen_range(-3.2..3.2)];
            let dq = [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)];
            assert!(p_is_positive_definite(&model, c * 1.001, &q, &dq));
        }
        let worst_q = [0.0, -std::f64::consts::FRAC_PI_2];
        assert!(!p_is_positive_definite(
            &model,
            c * 0.999,
            &worst_q,
            &[0.0, 1.0]
        ));
    }

    #[test]
    fn tight_bound_holds_on_random_samples_for_larger_arms() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for n in 3..=5 {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let speeds = vec![1.0; n];
            let c = tight_bound(&model, &speeds);
            let paper = paper_bound(&model, &speeds);
            assert!(
                c > 0.0 && c <= paper * (1.0 + 1e-9),
                "n={n}: tight {c} paper {paper}"
            );
            for _ in 0..3000 {
                let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-3.2..3.2)).collect();
                let dq: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
                assert!(
                    p_is_positive_definite(&model, c * 1.0001, &q, &dq),
                    "n={n}: sample beats the tight bound"
                );
            }
        }
    }
}
