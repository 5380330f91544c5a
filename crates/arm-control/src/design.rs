//! Design of the estimator/controller set from a scenario, done once at start-up (allocates):
//! linearisation about the operating point (eq. 43-45), the LQR gain (eq. 46-48), the optimal
//! observer gain (eq. 49-51) and its discretisation, and the NDO gain bounds (eq. 32/36).
//!
//! **Input convention of the LQR gain.** The paper's eq. (48) is reproduced (every entry within
//! 0.1) only when the LQR input is the *motor* torque τ of eq. (2), `u = N τ`, i.e. with
//! `B_τ = B_u N` where `B_u = [0; 0; 0; J⁻¹]` is the input matrix for the joint-side torque u
//! of eq. (1), and `R = diag(1, 5)` weighs τ. (With `B_u` itself the first entry would be −3.9
//! instead of −16.7.) So [`Design::lqr_gain`] maps the state error to τ, and the torque applied
//! to eq. (1) is `u_c = u_op + N (−K (x̃ − x_op))`.

use faer::linalg::solvers::Solve;
use faer::Mat;

use crate::bound::{paper_bound, tight_bound};
use crate::config::{LqrDesign, Scenario};
use crate::linalg::{self, RiccatiError};
use crate::model::ArmModel;
use crate::MAX_STATES;
use shared_types::MAX_LINKS;

/// Why a design failed; each variant says which part and why.
#[derive(Debug, thiserror::Error)]
pub enum DesignError {
    /// The LQR Riccati equation could not be solved.
    #[error("LQR design ({design:?}) failed: {source}")]
    Lqr {
        /// Continuous or discrete.
        design: LqrDesign,
        /// What the Riccati solver found.
        source: RiccatiError,
    },
    /// The observer's dual Riccati equation could not be solved.
    #[error("state observer design failed: {0}")]
    Observer(RiccatiError),
    /// c is below the numerically tight bound and the user did not override it.
    #[error(
        "ndo.c = {c} is below the tight stability bound {tight:.6} (P of eq. 30 is not positive \
         definite for some speed within ndo.max_joint_speed_rad_s); raise ndo.c or set \
         ndo.allow_gain_below_bound = true"
    )]
    GainBelowBound {
        /// Configured gain.
        c: f64,
        /// Tight bound.
        tight: f64,
    },
    /// The designed closed loop is not stable (should not happen for a valid LQR).
    #[error("designed {what} is unstable: spectral measure {value}")]
    Unstable {
        /// Which matrix.
        what: &'static str,
        /// Spectral abscissa (continuous) or radius (discrete).
        value: f64,
    },
}

/// Observer discretisation: `x̂_k = Φ x̂_{k−1} + Γ_u u_{k−1} + Γ₀ y_{k−1} + Γ₁ y_k
/// [+ Γ_f f̂_{k−1}]` (deviation coordinates), exact for u and f̂ held and y linear between
/// samples (first-order hold).
#[derive(Debug, Clone)]
pub struct ObserverMatrices {
    /// `[Φ | Γ_u | Γ₀ | Γ₁ | Γ_f]`, row-major, 4n rows and 4n + n + 2n + 2n (+ 2n) columns.
    /// Γ_f comes last so that the observer without it computes exactly what it always did.
    pub w: Vec<f64>,
    /// Number of columns of `w`.
    pub cols: usize,
    /// Number of Γ_f columns: 2n when the observer uses the NDO estimate, else 0.
    pub f_cols: usize,
}

/// Disturbance input map E (4n x 2n) at the operating point: f_dis,1 accelerates the links
/// through M⁻¹(q_op), f_dis,2 the motors through J⁻¹, exactly as in eq. (1)-(2).
pub fn disturbance_input(model: &ArmModel, x_op: &[f64]) -> Mat<f64> {
    let n = model.n();
    let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
    model.mass_matrix(&x_op[..n], &mut m);
    let mm = Mat::<f64>::from_fn(n, n, |i, j| m[i][j]);
    let m_inv = mm.partial_piv_lu().solve(Mat::<f64>::identity(n, n));
    let j = model.motor_inertia();
    let mut e = Mat::<f64>::zeros(4 * n, 2 * n);
    for r in 0..n {
        for c in 0..n {
            e[(2 * n + r, c)] = m_inv[(r, c)];
        }
        e[(3 * n + r, n + r)] = 1.0 / j[r];
    }
    e
}

/// The designed gains and bounds, shared by estimator, controller and reports.
#[derive(Debug, Clone)]
pub struct Design {
    /// Number of links.
    pub n: usize,
    /// Loop period [s].
    pub dt: f64,
    /// Nominal model (what estimator and controller believe).
    pub model: ArmModel,
    /// Operating point x_op (4n) the model is linearised about and the arm regulated to.
    pub x_op: [f64; MAX_STATES],
    /// Torque holding the operating point, u_op = h(q_L,op) (n).
    pub u_op: [f64; MAX_LINKS],
    /// Linearised A (4n x 4n) of eq. (45).
    pub A: Mat<f64>,
    /// Input matrix for the joint-side torque u of eq. (1) (4n x n).
    pub B_u: Mat<f64>,
    /// LQR gain in the convention of eq. (48): rows = motor torques τ = u/N, columns = the 4n
    /// states of eq. (41); `u_c = u_op + N (−K (x̃ − x_op))`. See the module docs.
    pub lqr_gain: Mat<f64>,
    /// Relative residual of the LQR Riccati solution.
    pub lqr_residual: f64,
    /// Continuous observer gain Gᵀ (4n x 2n) of eq. (49): `lqr(Aᵀ, Cᵀ, W, V)` transposed.
    pub observer_gain: Mat<f64>,
    /// Discrete observer matrices at the loop rate.
    pub observer: ObserverMatrices,
    /// Disturbance input map E (4n x 2n) at the operating point, see [`disturbance_input`].
    pub E_f: Mat<f64>,
    /// NDO gain c.
    pub ndo_c: f64,
    /// Sufficient bound of the paper (eq. 32 for n = 2, eq. 36 otherwise).
    pub ndo_c_bound_paper: f64,
    /// Numerically tight bound (smallest c with P of eq. 30 positive definite).
    pub ndo_c_bound_tight: f64,
    /// Human-readable warnings (e.g. c below the paper's bound).
    pub warnings: Vec<String>,
}

/// Analytic linearisation of eq. (41) about a static equilibrium (q̇ = 0, the torque balancing
/// gravity): returns (A, B_u). At an equilibrium the derivative of M⁻¹ multiplies a zero
/// residual and b is quadratic in q̇, so only springs and the gravity Jacobian remain.
pub fn linearize(model: &ArmModel, x_op: &[f64]) -> (Mat<f64>, Mat<f64>) {
    let n = model.n();
    let ns = 4 * n;
    let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
    model.mass_matrix(&x_op[..n], &mut m);
    let mut dh = [[0.0; MAX_LINKS]; MAX_LINKS];
    model.gravity_jacobian(&x_op[..n], &mut dh);
    let mm = Mat::<f64>::from_fn(n, n, |i, j| m[i][j]);
    let k = model.stiffness();
    let j = model.motor_inertia();
    // M⁻¹ (−∂h/∂q − K) and M⁻¹ K.
    let lhs_ql = Mat::<f64>::from_fn(n, n, |r, c| -dh[r][c] - if r == c { k[r] } else { 0.0 });
    let lhs_qa = Mat::<f64>::from_fn(n, n, |r, c| if r == c { k[r] } else { 0.0 });
    let lu = mm.partial_piv_lu();
    let s_ql = lu.solve(&lhs_ql);
    let s_qa = lu.solve(&lhs_qa);
    let mut a = Mat::<f64>::zeros(ns, ns);
    for i in 0..2 * n {
        a[(i, 2 * n + i)] = 1.0;
    }
    for r in 0..n {
        for c in 0..n {
            a[(2 * n + r, c)] = s_ql[(r, c)];
            a[(2 * n + r, n + c)] = s_qa[(r, c)];
        }
        a[(3 * n + r, r)] = k[r] / j[r];
        a[(3 * n + r, n + r)] = -k[r] / j[r];
    }
    let mut b = Mat::<f64>::zeros(ns, n);
    for r in 0..n {
        b[(3 * n + r, r)] = 1.0 / j[r];
    }
    (a, b)
}

/// Central finite-difference Jacobians of f(x, u, 0) at (x, u): (∂f/∂x, ∂f/∂u).
pub fn linearize_fd(model: &ArmModel, x: &[f64], u: &[f64], eps: f64) -> (Mat<f64>, Mat<f64>) {
    let n = model.n();
    let ns = 4 * n;
    let zero = [0.0; 2 * MAX_LINKS];
    let mut a = Mat::<f64>::zeros(ns, ns);
    let mut b = Mat::<f64>::zeros(ns, n);
    let mut fp = [0.0; MAX_STATES];
    let mut fm = [0.0; MAX_STATES];
    for c in 0..ns {
        let mut xp = x[..ns].to_vec();
        let mut xm = x[..ns].to_vec();
        xp[c] += eps;
        xm[c] -= eps;
        model.derivative(&xp, u, &zero, &mut fp);
        model.derivative(&xm, u, &zero, &mut fm);
        for r in 0..ns {
            a[(r, c)] = (fp[r] - fm[r]) / (2.0 * eps);
        }
    }
    for c in 0..n {
        let mut up = u[..n].to_vec();
        let mut um = u[..n].to_vec();
        up[c] += eps;
        um[c] -= eps;
        model.derivative(&x[..ns], &up, &zero, &mut fp);
        model.derivative(&x[..ns], &um, &zero, &mut fm);
        for r in 0..ns {
            b[(r, c)] = (fp[r] - fm[r]) / (2.0 * eps);
        }
    }
    (a, b)
}

fn diag(v: &[f64]) -> Mat<f64> {
    Mat::from_fn(v.len(), v.len(), |i, j| if i == j { v[i] } else { 0.0 })
}

/// Discretises the observer `x̂' = (A − L C) x̂ + B_u u [+ E f̂] + L y` at `dt` with u and f̂
/// held and y linear between samples, via one matrix exponential of the augmented system
/// `d/dt [x; u; y; ẏ; f̂] = [[A−LC, B_u, L, 0, E]; 0; [0, 0, 0, I, 0]; 0; 0]`.
pub fn discretize_observer(
    a: &Mat<f64>,
    b_u: &Mat<f64>,
    l: &Mat<f64>,
    e_f: Option<&Mat<f64>>,
    dt: f64,
) -> ObserverMatrices {
    let ns = a.nrows();
    let n = b_u.ncols();
    let p = l.ncols();
    let nf = e_f.map_or(0, |e| e.ncols());
    let dim = ns + n + 2 * p + nf;
    let mut big = Mat::<f64>::zeros(dim, dim);
    for r in 0..ns {
        for c in 0..ns {
            // A − L C with C = [I_2n 0]: only the first p columns change.
            big[(r, c)] = a[(r, c)] - if c < p { l[(r, c)] } else { 0.0 };
        }
        for c in 0..n {
            big[(r, ns + c)] = b_u[(r, c)];
        }
        for c in 0..p {
            big[(r, ns + n + c)] = l[(r, c)];
        }
        if let Some(e_f) = e_f {
            for c in 0..nf {
                big[(r, ns + n + 2 * p + c)] = e_f[(r, c)];
            }
        }
    }
    for i in 0..p {
        big[(ns + n + i, ns + n + p + i)] = 1.0;
    }
    let scaled = Mat::<f64>::from_fn(dim, dim, |r, c| big[(r, c)] * dt);
    let e = linalg::expm(scaled.as_ref());
    let cols = ns + n + 2 * p + nf;
    let mut w = vec![0.0; ns * cols];
    for r in 0..ns {
        for c in 0..ns + n {
            w[r * cols + c] = e[(r, c)];
        }
        for c in 0..p {
            let gy = e[(r, ns + n + c)];
            let gdy = e[(r, ns + n + p + c)] / dt;
            w[r * cols + ns + n + c] = gy - gdy; // Γ₀ multiplies y_{k−1}
            w[r * cols + ns + n + p + c] = gdy; // Γ₁ multiplies y_k
        }
        for c in 0..nf {
            w[r * cols + ns + n + 2 * p + c] = e[(r, ns + n + 2 * p + c)]; // Γ_f: f̂_{k−1}
        }
    }
    ObserverMatrices {
        w,
        cols,
        f_cols: nf,
    }
}

/// Refuses an LQR closed loop that is not stable: `A - B K` (continuous design) or its
/// zero-order-hold discretisation (discrete design).
#[allow(non_snake_case)] // the paper's symbols
fn check_lqr_stable(
    design: LqrDesign,
    A: &Mat<f64>,
    B_tau: &Mat<f64>,
    K: &Mat<f64>,
    dt: f64,
) -> Result<(), DesignError> {
    let acl = A - B_tau * K;
    let abscissa = match design {
        LqrDesign::Continuous => linalg::spectral_abscissa(acl.as_ref()),
        LqrDesign::Discrete => {
            let (ad, bd) = linalg::zoh(A.as_ref(), B_tau.as_ref(), dt);
            let rho = linalg::spectral_radius((&ad - &bd * K).as_ref());
            if rho >= 1.0 {
                return Err(DesignError::Unstable {
                    what: "discrete LQR closed loop",
                    value: rho,
                });
            }
            -1.0
        }
    };
    if abscissa >= 0.0 {
        return Err(DesignError::Unstable {
            what: "LQR closed loop A - B K",
            value: abscissa,
        });
    }
    Ok(())
}

/// The warnings about the NDO gain `c` against its bounds; below the tight bound it is
/// refused unless `ndo.allow_gain_below_bound` is set.
fn ndo_gain_warnings(
    s: &Scenario,
    c: f64,
    ndo_c_bound_paper: f64,
    ndo_c_bound_tight: f64,
) -> Result<Vec<String>, DesignError> {
    let n = s.n();
    let mut warnings = Vec::new();
    if c <= ndo_c_bound_tight {
        if !s.ndo.allow_gain_below_bound {
            return Err(DesignError::GainBelowBound {
                c,
                tight: ndo_c_bound_tight,
            });
        }
        warnings.push(format!(
            "ndo.c = {c} is below the tight bound {ndo_c_bound_tight:.4}; allowed by \
             ndo.allow_gain_below_bound, the NDO may diverge"
        ));
    }
    if c <= ndo_c_bound_paper {
        warnings.push(format!(
            "ndo.c = {c} is below the paper's sufficient bound {ndo_c_bound_paper:.4} \
             (eq. {}) but above the tight bound {ndo_c_bound_tight:.4}",
            if n == 2 { "32" } else { "36" }
        ));
    }
    Ok(warnings)
}

/// The LQR and observer gains of one linearisation (A, B_u) at state `x`: what
/// [`Design::new`] computes at the operating point, and what a schedule along a path computes
/// at each of its points.
#[derive(Debug, Clone)]
pub struct PointGains {
    /// LQR gain (motor-torque convention, see the module docs).
    pub K: Mat<f64>,
    /// Relative residual of its Riccati solution.
    pub lqr_residual: f64,
    /// Continuous observer gain Gᵀ.
    pub L: Mat<f64>,
    /// Discrete observer matrices.
    pub observer: ObserverMatrices,
    /// Disturbance input map E at `x`.
    pub E_f: Mat<f64>,
}

/// The gains of the scenario's weights for the linearisation (A, B_u) of `model` at `x`.
#[allow(non_snake_case)] // the paper's symbols
pub fn gains_at(
    s: &Scenario,
    model: &ArmModel,
    x: &[f64],
    A: &Mat<f64>,
    B_u: &Mat<f64>,
) -> Result<PointGains, DesignError> {
    let n = s.n();
    let ns = 4 * n;
    let dt = s.dt();
    let gear = model.gear_ratio();
    let B_tau = Mat::<f64>::from_fn(ns, n, |r, c| B_u[(r, c)] * gear[c]);
    let q = diag(&s.lqr.q_diag);
    let r = diag(&s.lqr.r_diag);
    let design = s.lqr.design;
    let lqr = match design {
        LqrDesign::Continuous => linalg::care(A.as_ref(), B_tau.as_ref(), q.as_ref(), r.as_ref()),
        LqrDesign::Discrete => {
            let (ad, bd) = linalg::zoh(A.as_ref(), B_tau.as_ref(), dt);
            linalg::dare(ad.as_ref(), bd.as_ref(), q.as_ref(), r.as_ref())
        }
    }
    .map_err(|source| DesignError::Lqr { design, source })?;
    let K = lqr.K;
    // Observer: lqr(Aᵀ, Cᵀ, W, V) gives G (2n x 4n); the observer gain is Gᵀ.
    let p = 2 * n;
    let ct = Mat::<f64>::from_fn(ns, p, |r, c| if r == c { 1.0 } else { 0.0 });
    let w = diag(&s.observer.w_diag);
    let v = diag(&s.observer.v_diag);
    let obs = linalg::care(A.transpose(), ct.as_ref(), w.as_ref(), v.as_ref())
        .map_err(DesignError::Observer)?;
    let L = obs.K.transpose().to_owned();
    // Stability of what was designed, stated rather than assumed.
    check_lqr_stable(design, A, &B_tau, &K, dt)?;
    let e_f = disturbance_input(model, x);
    let observer = discretize_observer(
        A,
        B_u,
        &L,
        s.observer.use_disturbance_estimate.then_some(&e_f),
        dt,
    );
    Ok(PointGains {
        K,
        lqr_residual: lqr.residual,
        L,
        observer,
        E_f: e_f,
    })
}

impl Design {
    /// Designs everything for a validated scenario.
    pub fn new(s: &Scenario) -> Result<Self, DesignError> {
        let n = s.n();
        let dt = s.dt();
        let model = ArmModel::new(&s.arm);
        let mut x_op = [0.0; MAX_STATES];
        let mut u_op = [0.0; MAX_LINKS];
        model.equilibrium(&s.setpoint(), &mut x_op, &mut u_op);
        let (A, B_u) = linearize(&model, &x_op);
        let PointGains {
            K,
            lqr_residual,
            L,
            observer,
            E_f: e_f,
        } = gains_at(s, &model, &x_op, &A, &B_u)?;
        let speeds = s.max_joint_speed();
        let ndo_c_bound_paper = paper_bound(&model, &speeds);
        let ndo_c_bound_tight = tight_bound(&model, &speeds);
        let c = s.ndo.c;
        let warnings = ndo_gain_warnings(s, c, ndo_c_bound_paper, ndo_c_bound_tight)?;
        Ok(Self {
            n,
            dt,
            model,
            x_op,
            u_op,
            A,
            B_u,
            lqr_gain: K,
            lqr_residual,
            observer_gain: L,
            observer,
            E_f: e_f,
            ndo_c: c,
            ndo_c_bound_paper,
            ndo_c_bound_tight,
            warnings,
        })
    }

    /// A matrix as nested rows, for `summary.json`.
    pub fn rows(m: &Mat<f64>) -> Vec<Vec<f64>> {
        (0..m.nrows())
            .map(|r| (0..m.ncols()).map(|c| m[(r, c)]).collect())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::tests::random_arm;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Eq. (48) as printed.
    const K48: [[f64; 8]; 2] = [
        [-16.7, 45.6, 22.8, -47.2, 5.4, 2.2, 5.6, -2.5],
        [5.8, -6.9, -5.1, 9.6, 2.6, 0.7, -0.5, 2.9],
    ];

    #[test]
    fn continuous_lqr_reproduces_eq_48_within_0_1() {
        let d = Design::new(&Scenario::paper_two_link()).unwrap();
        for (r, row) in K48.iter().enumerate() {
            for (c, k) in row.iter().enumerate() {
                let got = d.lqr_gain[(r, c)];
                assert!((got - k).abs() < 0.1, "K[{r}][{c}] = {got}, paper {k}");
            }
        }
    }

    #[test]
    fn analytic_linearisation_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(44);
        for n in 1..=6 {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let q0: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.5..1.5)).collect();
            let mut x0 = [0.0; MAX_STATES];
            let mut u0 = [0.0; MAX_LINKS];
            model.equilibrium(&q0, &mut x0, &mut u0);
            let (a, b) = linearize(&model, &x0);
            let (afd, bfd) = linearize_fd(&model, &x0, &u0, 1e-6);
            let scale = 1.0 + a.norm_max();
            assert!((&a - &afd).norm_max() < 1e-5 * scale, "n={n} A");
            assert!(
                (&b - &bfd).norm_max() < 1e-6 * (1.0 + b.norm_max()),
                "n={n} B"
            );
        }
    }

    #[test]
    fn discrete_lqr_design_is_schur_stable_and_agrees_with_continuous_where_well_posed() {
        let mut s = Scenario::paper_two_link();
        s.lqr.design = LqrDesign::Discrete;
        // Design::new rejects a discrete closed loop with spectral radius >= 1.
        let dd = Design::new(&s).unwrap();
        let dc = Design::new(&Scenario::paper_two_link()).unwrap();
        // scipy gives the same split (see crates/arm-control/fixtures/gen_linalg.py): at 1 kHz the speed
        // gains and the rigid-body position gains (q_L and q_a moving together) agree with the
        // continuous design, while the gains on the stiff spring deflection q_L − q_a are weakly
        // determined by the cost and differ (−0.71 vs −16.7 for K[0][0]).
        for r in 0..2 {
            for c in 4..8 {
                let (a, b) = (dd.lqr_gain[(r, c)], dc.lqr_gain[(r, c)]);
                assert!(
                    (a - b).abs() < 0.05 * b.abs().max(1.0),
                    "K[{r}][{c}]: {a} vs {b}"
                );
            }
            for j in 0..2 {
                let rigid = |k: &Mat<f64>| k[(r, j)] + k[(r, 2 + j)];
                let (a, b) = (rigid(&dd.lqr_gain), rigid(&dc.lqr_gain));
                assert!(
                    (a - b).abs() < 0.05 * b.abs().max(1.0),
                    "rigid K[{r}][{j}]: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn gain_below_tight_bound_is_an_error_unless_overridden() {
        let mut s = Scenario::paper_two_link();
        s.ndo.c = 3.0;
        match Design::new(&s) {
            Err(DesignError::GainBelowBound { c, tight }) => {
                assert_eq!(c, 3.0);
                assert!((tight - 4.0).abs() < 1e-9);
            }
            other => panic!("expected GainBelowBound, got {other:?}"),
        }
        s.ndo.allow_gain_below_bound = true;
        let d = Design::new(&s).unwrap();
        assert!(d
            .warnings
            .iter()
            .any(|w| w.contains("below the tight bound")));
    }

    #[test]
    fn observer_gain_is_hurwitz_with_poles_near_270_rad_s() {
        let d = Design::new(&Scenario::paper_two_link()).unwrap();
        let n = d.n;
        let c = Mat::<f64>::from_fn(2 * n, 4 * n, |r, c| if r == c { 1.0 } else { 0.0 });
        let ae = &d.A - &d.observer_gain * &c;
        let ev = linalg::eigenvalues(ae.as_ref());
        let fastest = ev.iter().map(|(re, _)| -re).fold(0.0, f64::max);
        assert!(ev.iter().all(|(re, _)| *re < 0.0));
        assert!(fastest > 150.0 && fastest < 500.0, "fastest pole {fastest}");
    }
}
