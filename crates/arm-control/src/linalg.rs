//! Design-time dense linear algebra for control design.
//!
//! Matrix exponential and exact zero-order-hold discretisation, spectra, PBH
//! stabilizability/detectability tests and the continuous and discrete algebraic Riccati
//! equations (CARE/DARE) behind the LQR gain of eq. (45)-(48) and the optimal observer of
//! eq. (49)-(51).
//!
//! Everything here allocates and is meant for design time only (gain computation at
//! start-up, offline studies, tests), never for the real-time loops. Sizes in this project
//! are at most 64 states (4 n, n <= 16 links) and 16 inputs; the algorithms are O(n^3) per
//! iteration and a 64-state, 16-input CARE or DARE takes about 0.1-0.2 s (most of it in the
//! PBH tests, one complex SVD per marginal or unstable eigenvalue).
//!
//! faer has no Riccati or Lyapunov solver, so they are built here from faer's LU, QR,
//! Cholesky, SVD and eigenvalue routines:
//!
//! * [`care`]: matrix sign function of the (balanced) Hamiltonian with determinant scaling
//!   (Byers 1987, Kenney & Laub 1995), X from the least-squares system of the sign's
//!   blocks, then Newton-Kleinman refinement whose Lyapunov equations are again solved by
//!   a sign iteration (Roberts 1971).
//! * [`dare`]: structure-preserving doubling algorithm (SDA, Chu, Fan & Lin 2005), then
//!   Newton-Hewer refinement whose Stein equations are solved by squared Smith iteration.
//! * [`expm`]: scaling and squaring with Pade approximants (Higham 2005) and the degree and
//!   scaling selection of Al-Mohy & Higham 2009, as in `scipy.linalg.expm`.

use faer::linalg::solvers::{DenseSolveCore, Solve, SolveLstsq};
use faer::{c64, Mat, MatRef, Side};

/// Continuous or discrete time, for stability/stabilizability tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeDomain {
    /// `dx/dt = A x + B u`; stable means `Re λ < 0`.
    Continuous,
    /// `x[k+1] = A x[k] + B u[k]`; stable means `|λ| < 1`.
    Discrete,
}

/// Result of a Riccati solve. X symmetric PSD, K the optimal gain.
#[derive(Debug, Clone)]
pub struct RiccatiSolution {
    /// Stabilizing solution of the Riccati equation, symmetric positive semidefinite (n x n).
    pub X: Mat<f64>,
    /// Optimal state-feedback gain, `u = -K x` (m x n).
    pub K: Mat<f64>,
    /// Iterations spent: sign-function (CARE) or doubling (DARE) steps plus accepted
    /// Newton refinement steps.
    pub iterations: usize,
    /// relative Frobenius residual ||res||_F / max(1, ||X||_F)
    pub residual: f64,
}

/// Why a Riccati equation could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RiccatiError {
    /// (A,B) has an uncontrollable mode that is not stable: eigenvalue re + i im
    #[error("(A, B) is not stabilizable: the mode at eigenvalue {re} {im:+}i is uncontrollable and not stable")]
    NotStabilizable {
        /// Real part of the offending eigenvalue of A.
        re: f64,
        /// Imaginary part of the offending eigenvalue of A.
        im: f64,
    },
    /// (A, Q^{1/2}) has an unobservable mode that is not stable
    #[error("(A, Q^1/2) is not detectable: the mode at eigenvalue {re} {im:+}i is unobservable and not stable")]
    NotDetectable {
        /// Real part of the offending eigenvalue of A.
        re: f64,
        /// Imaginary part of the offending eigenvalue of A.
        im: f64,
    },
    /// The input weight R (its symmetric part) is not positive definite.
    #[error("R is not positive definite: smallest eigenvalue {min_eigenvalue}")]
    RNotPositiveDefinite {
        /// Smallest eigenvalue of the symmetric part of R.
        min_eigenvalue: f64,
    },
    /// The state weight Q (its symmetric part) is not positive semidefinite.
    #[error("Q is not positive semidefinite: smallest eigenvalue {min_eigenvalue}")]
    QNotPositiveSemidefinite {
        /// Smallest eigenvalue of the symmetric part of Q.
        min_eigenvalue: f64,
    },
    /// The iteration did not reach a usable stabilizing solution.
    #[error("Riccati iteration did not converge: relative residual {residual:e} after {iterations} iterations")]
    NotConverged {
        /// Iterations spent before giving up.
        iterations: usize,
        /// Best relative residual reached (infinite if the iterate broke down).
        residual: f64,
    },
    /// any NaN/inf in the inputs
    #[error("A, B, Q or R contains NaN or infinity")]
    NonFinite,
}

// ----------------------------------------------------------------------------------------
// Tolerances
// ----------------------------------------------------------------------------------------

/// `sqrt(eps)`: eigenvalues this close (relative to ||A||) to the stability boundary are
/// treated as marginal in the PBH tests; computed eigenvalues of Jordan blocks (e.g. the
/// rigid-body modes of the arm) are only accurate to about this level.
const SQRT_EPS: f64 = 1.490_116_119_384_765_6e-8;
/// PBH rank test: `[A - λI, B]` is rank deficient when `σ_min <= PBH_RTOL σ_max`. A truly
/// uncontrollable mode gives `σ_min ≈ eps ||A||` (backward error of the computed λ).
const PBH_RTOL: f64 = 1e-10;
/// R is positive definite when `λ_min(R) > PD_RTOL |λ|_max(R)` (condition number < 1e14).
const PD_RTOL: f64 = 1e-14;
/// Q is positive semidefinite when `λ_min(Q) >= -PSD_RTOL |λ|_max(Q)` (round-off of Q = CᵀC).
const PSD_RTOL: f64 = 1e-10;
/// Residual below which the solution counts as converged; Newton refinement goes on below it
/// only while each step still gains at least a factor 4.
const RESIDUAL_GOOD: f64 = 1e-10;
/// Residual above which the solve is reported as [`RiccatiError::NotConverged`].
const RESIDUAL_BAD: f64 = 1e-6;
/// Iteration caps. Sign iterations with determinant scaling need ~10-20 steps; doubling
/// converges like ρ^(2^k) so 64 steps cover any ρ < 1 representable in f64.
const SIGN_MAX_ITER: usize = 100;
const DOUBLING_MAX_ITER: usize = 64;
const NEWTON_MAX_ITER: usize = 10;

// ----------------------------------------------------------------------------------------
// Small helpers
// ----------------------------------------------------------------------------------------

/// Symmetric part `(M + Mᵀ)/2`.
fn sym(m: MatRef<'_, f64>) -> Mat<f64> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| 0.5 * (m[(i, j)] + m[(j, i)]))
}

/// Induced 1-norm (largest absolute column sum), as used by the expm degree selection.
fn norm1(m: MatRef<'_, f64>) -> f64 {
    (0..m.ncols())
        .map(|j| (0..m.nrows()).map(|i| m[(i, j)].abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

fn fro(m: MatRef<'_, f64>) -> f64 {
    m.norm_l2()
}

/// Inverse and `ln|det|` via partial-pivoting LU, `None` if singular or non-finite.
fn inv_logdet(m: MatRef<'_, f64>) -> Option<(Mat<f64>, f64)> {
    let lu = m.partial_piv_lu();
    let u = lu.U();
    let logdet: f64 = (0..u.nrows()).map(|i| u[(i, i)].abs().ln()).sum();
    if !logdet.is_finite() {
        return None;
    }
    let inv = lu.inverse();
    inv.is_all_finite().then_some((inv, logdet))
}

fn assert_square(m: MatRef<'_, f64>, name: &str) {
    assert!(
        m.nrows() == m.ncols(),
        "{name} must be square, got {}x{}",
        m.nrows(),
        m.ncols()
    );
}

// ----------------------------------------------------------------------------------------
// Matrix exponential
// ----------------------------------------------------------------------------------------

const PADE3: [f64; 4] = [120., 60., 12., 1.];
const PADE5: [f64; 6] = [30240., 15120., 3360., 420., 30., 1.];
const PADE7: [f64; 8] = [
    17297280., 8648640., 1995840., 277200., 25200., 1512., 56., 1.,
];
const PADE9: [f64; 10] = [
    17643225600.,
    8821612800.,
    2075673600.,
    302702400.,
    30270240.,
    2162160.,
    110880.,
    3960.,
    90.,
    1.,
];
const PADE13: [f64; 14] = [
    64764752532480000.,
    32382376266240000.,
    7771770303897600.,
    1187353796428800.,
    129060195264000.,
    10559470521600.,
    670442572800.,
    33522128640.,
    1323241920.,
    40840800.,
    960960.,
    16380.,
    182.,
    1.,
];
/// θ_m of Higham 2005 Table 2.3: the largest ||A|| for which the [m/m] Padé approximant
/// has backward error below the unit roundoff. θ_13 = 4.25 (instead of 5.37) is the value
/// Al-Mohy & Higham 2009 use together with their ℓ correction, as SciPy does.
const THETA3: f64 = 1.495585217958292e-2;
const THETA5: f64 = 2.539_398_330_063_23e-1;
const THETA7: f64 = 9.504178996162932e-1;
const THETA9: f64 = 2.097847961257068e0;
const THETA13: f64 = 4.25;

/// Al-Mohy & Higham 2009 eq. (5.4)-(5.5): extra scaling steps needed so that the Padé
/// truncation error of degree m is below eps even for very non-normal A.
fn expm_ell(a: MatRef<'_, f64>, m: usize) -> u32 {
    let p = 2 * m + 1;
    // |c_{2m+1}|^{-1} = C(2m, m) (2m+1)!, exact enough in f64 (≈1.1e35 for m = 13).
    let mut binom = 1.0;
    for k in 0..m {
        binom = binom * (2 * m - k) as f64 / (k + 1) as f64;
    }
    let fact: f64 = (1..=p).map(|k| k as f64).product();
    let abs_c_recip = binom * fact;
    // ||(|A|)^p||_1 = max entry of 1ᵀ |A|^p, exactly, by p vector-matrix products.
    let n = a.nrows();
    let mut v = vec![1.0; n];
    for _ in 0..p {
        v = (0..n)
            .map(|j| (0..n).map(|i| v[i] * a[(i, j)].abs()).sum())
            .collect();
    }
    let abs_pow_norm = v.iter().copied().fold(0.0, f64::max);
    if abs_pow_norm == 0.0 {
        return 0;
    }
    let alpha = abs_pow_norm / (norm1(a) * abs_c_recip);
    let u = f64::EPSILON / 2.0;
    let value = ((alpha / u).log2() / (2 * m) as f64).ceil();
    if value > 0.0 {
        value as u32
    } else {
        0
    }
}

/// `(U, V)` of the [m/m] Padé approximant for m in {3, 5, 7, 9}, from even powers
/// `pows = [A², A⁴, ...]`.
fn pade_uv(a: MatRef<'_, f64>, pows: &[&Mat<f64>], b: &[f64]) -> (Mat<f64>, Mat<f64>) {
    let n = a.nrows();
    let mut u_inner = Mat::<f64>::identity(n, n) * b[1];
    let mut v = Mat::<f64>::identity(n, n) * b[0];
    for (k, p) in pows.iter().enumerate() {
        u_inner += *p * b[2 * k + 3];
        v += *p * b[2 * k + 2];
    }
    (a * &u_inner, v)
}

/// `(V - U)⁻¹ (V + U)`.
fn pade_solve(u: Mat<f64>, v: Mat<f64>) -> Mat<f64> {
    let p = &v + &u;
    let q = &v - &u;
    q.partial_piv_lu().solve(&p)
}

/// Matrix exponential `e^A` by scaling and squaring with Padé approximants.
///
/// Degree (3, 5, 7, 9 or 13) and scaling are chosen as in Al-Mohy & Higham 2009 (the
/// algorithm of `scipy.linalg.expm`, a refinement of Higham 2005 that avoids
/// over-scaling), with exact 1-norms of the matrix powers. Accurate to about 1e-13
/// relative for the well-conditioned matrices of this project. A non-finite input gives
/// an all-NaN result.
///
/// # Panics
/// If `a` is not square.
pub fn expm(a: MatRef<'_, f64>) -> Mat<f64> {
    assert_square(a, "expm: A");
    let n = a.nrows();
    if n == 0 {
        return Mat::zeros(0, 0);
    }
    if !a.is_all_finite() {
        return Mat::full(n, n, f64::NAN);
    }
    let a2 = a * a;
    let a4 = &a2 * &a2;
    let a6 = &a4 * &a2;
    let d4 = norm1(a4.as_ref()).powf(1.0 / 4.0);
    let d6 = norm1(a6.as_ref()).powf(1.0 / 6.0);

    let eta1 = d4.max(d6);
    if eta1 < THETA3 && expm_ell(a, 3) == 0 {
        let (u, v) = pade_uv(a, &[&a2], &PADE3);
        return pade_solve(u, v);
    }
    if eta1 < THETA5 && expm_ell(a, 5) == 0 {
        let (u, v) = pade_uv(a, &[&a2, &a4], &PADE5);
        return pade_solve(u, v);
    }
    let a8 = &a6 * &a2;
    let d8 = norm1(a8.as_ref()).powf(1.0 / 8.0);
    let eta3 = d6.max(d8);
    if eta3 < THETA7 && expm_ell(a, 7) == 0 {
        let (u, v) = pade_uv(a, &[&a2, &a4, &a6], &PADE7);
        return pade_solve(u, v);
    }
    if eta3 < THETA9 && expm_ell(a, 9) == 0 {
        let (u, v) = pade_uv(a, &[&a2, &a4, &a6, &a8], &PADE9);
        return pade_solve(u, v);
    }
    let a10 = &a4 * &a6;
    let d10 = norm1(a10.as_ref()).powf(1.0 / 10.0);
    let eta5 = eta3.min(d8.max(d10));
    let mut s: i32 = if eta5 == 0.0 {
        0
    } else {
        ((eta5 / THETA13).log2().ceil() as i32).max(0)
    };
    let scaled = a * 2f64.powi(-s);
    s += expm_ell(scaled.as_ref(), 13) as i32;

    let b = &PADE13;
    let a1 = a * 2f64.powi(-s);
    let a2 = a2 * 2f64.powi(-2 * s);
    let a4 = a4 * 2f64.powi(-4 * s);
    let a6 = a6 * 2f64.powi(-6 * s);
    let ident = Mat::<f64>::identity(n, n);
    let u2 = &a6 * (&a6 * b[13] + &a4 * b[11] + &a2 * b[9]);
    let u = &a1 * (u2 + &a6 * b[7] + &a4 * b[5] + &a2 * b[3] + &ident * b[1]);
    let v2 = &a6 * (&a6 * b[12] + &a4 * b[10] + &a2 * b[8]);
    let v = v2 + &a6 * b[6] + &a4 * b[4] + &a2 * b[2] + &ident * b[0];
    let mut e = pade_solve(u, v);
    for _ in 0..s {
        e = &e * &e;
    }
    e
}

/// Exact zero-order-hold discretisation: `[[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)`.
///
/// Returns `(Ad, Bd)` with `Ad = e^{A dt}`, `Bd = ∫_0^dt e^{A s} ds B`.
///
/// # Panics
/// If `a` is not square or `b` has a different number of rows.
pub fn zoh(a: MatRef<'_, f64>, b: MatRef<'_, f64>, dt: f64) -> (Mat<f64>, Mat<f64>) {
    assert_square(a, "zoh: A");
    let n = a.nrows();
    let m = b.ncols();
    assert!(
        b.nrows() == n,
        "zoh: B must have {n} rows, got {}",
        b.nrows()
    );
    let big = Mat::from_fn(n + m, n + m, |i, j| match (i < n, j < n) {
        (true, true) => a[(i, j)] * dt,
        (true, false) => b[(i, j - n)] * dt,
        _ => 0.0,
    });
    let e = expm(big.as_ref());
    (
        e.as_ref().submatrix(0, 0, n, n).to_owned(),
        e.as_ref().submatrix(0, n, n, m).to_owned(),
    )
}

// ----------------------------------------------------------------------------------------
// Spectra
// ----------------------------------------------------------------------------------------

/// Eigenvalues `(re, im)` of a general real square matrix, in faer's order (complex
/// pairs adjacent). If the QR algorithm fails (or the input is not finite), every entry
/// is `(NaN, NaN)` so that stability tests on the result fail.
///
/// # Panics
/// If `m` is not square.
pub fn eigenvalues(m: MatRef<'_, f64>) -> Vec<(f64, f64)> {
    assert_square(m, "eigenvalues: M");
    let n = m.nrows();
    if !m.is_all_finite() {
        return vec![(f64::NAN, f64::NAN); n];
    }
    match m.eigenvalues() {
        Ok(ev) => ev.iter().map(|z| (z.re, z.im)).collect(),
        Err(_) => vec![(f64::NAN, f64::NAN); n],
    }
}

/// Eigenvalues of the symmetric part `(M + Mᵀ)/2`, ascending. All NaN if the input is not
/// finite or the solver fails.
///
/// # Panics
/// If `m` is not square.
pub fn sym_eigenvalues(m: MatRef<'_, f64>) -> Vec<f64> {
    assert_square(m, "sym_eigenvalues: M");
    let n = m.nrows();
    if !m.is_all_finite() {
        return vec![f64::NAN; n];
    }
    match sym(m).self_adjoint_eigenvalues(Side::Lower) {
        Ok(ev) => ev,
        Err(_) => vec![f64::NAN; n],
    }
}

/// Symmetric square root `Q^{1/2}` of a PSD matrix (of its symmetric part); negative
/// round-off eigenvalues are clipped to 0. All NaN if the eigensolver fails.
///
/// # Panics
/// If `q` is not square.
pub fn psd_sqrt(q: MatRef<'_, f64>) -> Mat<f64> {
    assert_square(q, "psd_sqrt: Q");
    let n = q.nrows();
    if !q.is_all_finite() {
        return Mat::full(n, n, f64::NAN);
    }
    let Ok(evd) = sym(q).self_adjoint_eigen(Side::Lower) else {
        return Mat::full(n, n, f64::NAN);
    };
    let u = evd.U();
    let s = evd.S().column_vector();
    let us = Mat::from_fn(n, n, |i, j| u[(i, j)] * s[j].max(0.0).sqrt());
    sym((&us * u.transpose()).as_ref())
}

/// Spectral abscissa `max Re λ`; NaN if any eigenvalue is NaN (so `< 0` tests fail).
///
/// # Panics
/// If `a` is not square.
pub fn spectral_abscissa(a: MatRef<'_, f64>) -> f64 {
    nan_max(eigenvalues(a).into_iter().map(|(re, _)| re))
}

/// Spectral radius `max |λ|`; NaN if any eigenvalue is NaN (so `< 1` tests fail).
///
/// # Panics
/// If `a` is not square.
pub fn spectral_radius(a: MatRef<'_, f64>) -> f64 {
    nan_max(eigenvalues(a).into_iter().map(|(re, im)| re.hypot(im)))
}

/// Maximum that propagates NaN (`f64::max` would silently drop it).
fn nan_max(it: impl Iterator<Item = f64>) -> f64 {
    it.fold(f64::NEG_INFINITY, |acc, x| {
        if x.is_nan() || acc.is_nan() {
            f64::NAN
        } else {
            acc.max(x)
        }
    })
}

// ----------------------------------------------------------------------------------------
// PBH tests
// ----------------------------------------------------------------------------------------

/// PBH test on `[A - λI, B]` for every eigenvalue λ of A that is not strictly stable.
fn pbh(a: MatRef<'_, f64>, b: MatRef<'_, f64>, domain: TimeDomain) -> Result<(), (f64, f64)> {
    let n = a.nrows();
    let m = b.ncols();
    let margin = SQRT_EPS * fro(a).max(1.0);
    for (re, im) in eigenvalues(a) {
        if re.is_nan() || im.is_nan() {
            return Err((re, im));
        }
        // Real A and B: λ and its conjugate pass or fail together.
        if im < 0.0 {
            continue;
        }
        let marginal = match domain {
            TimeDomain::Continuous => re >= -margin,
            TimeDomain::Discrete => re.hypot(im) >= 1.0 - margin,
        };
        if !marginal {
            continue;
        }
        let pencil = Mat::<c64>::from_fn(n, n + m, |i, j| {
            if j < n {
                let d = if i == j {
                    c64::new(re, im)
                } else {
                    c64::new(0.0, 0.0)
                };
                c64::new(a[(i, j)], 0.0) - d
            } else {
                c64::new(b[(i, j - n)], 0.0)
            }
        });
        let sv = pencil.singular_values().map_err(|_| (re, im))?;
        let smax = sv.first().copied().unwrap_or(0.0);
        let smin = sv.get(n - 1).copied().unwrap_or(0.0);
        if smin <= PBH_RTOL * smax {
            return Err((re, im));
        }
    }
    Ok(())
}

/// PBH stabilizability test of `(A, B)`.
///
/// Every eigenvalue λ of A with `Re λ >= -tol` (continuous) or `|λ| >= 1 - tol`
/// (discrete), `tol = sqrt(eps) max(1, ||A||_F)`, must have `rank [A - λI, B] = n`, judged
/// from the singular values of that complex matrix: rank deficient when
/// `σ_n <= 1e-10 σ_1`. `Err((re, im))` gives the first offending eigenvalue.
///
/// # Panics
/// If `a` is not square or `b` has a different number of rows.
pub fn check_stabilizable(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    domain: TimeDomain,
) -> Result<(), (f64, f64)> {
    assert_square(a, "check_stabilizable: A");
    assert!(
        b.nrows() == a.nrows(),
        "check_stabilizable: B must have {} rows, got {}",
        a.nrows(),
        b.nrows()
    );
    pbh(a, b, domain)
}

/// PBH detectability test of `(A, C)`: the dual of [`check_stabilizable`], i.e. `(Aᵀ, Cᵀ)`
/// stabilizable (`rank [A - λI; C] = n` for every eigenvalue that is not strictly stable).
///
/// # Panics
/// If `a` is not square or `c` has a different number of columns.
pub fn check_detectable(
    a: MatRef<'_, f64>,
    c: MatRef<'_, f64>,
    domain: TimeDomain,
) -> Result<(), (f64, f64)> {
    assert_square(a, "check_detectable: A");
    assert!(
        c.ncols() == a.nrows(),
        "check_detectable: C must have {} columns, got {}",
        a.nrows(),
        c.ncols()
    );
    pbh(a.transpose(), c.transpose(), domain)
}

// ----------------------------------------------------------------------------------------
// Riccati equations
// ----------------------------------------------------------------------------------------

/// Validated Riccati data.
struct Checked {
    /// Symmetric part of Q.
    q: Mat<f64>,
    /// Symmetric part of R.
    r: Mat<f64>,
    /// `R⁻¹ Bᵀ` by Cholesky.
    rinv_bt: Mat<f64>,
}

/// Checks shared by [`care`] and [`dare`], in the order documented on [`care`].
fn validate(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    r: MatRef<'_, f64>,
    domain: TimeDomain,
) -> Result<Checked, RiccatiError> {
    let n = a.nrows();
    let m = b.ncols();
    assert!(
        n > 0 && m > 0,
        "Riccati: need at least one state and one input"
    );
    assert_square(a, "Riccati: A");
    assert!(
        b.nrows() == n,
        "Riccati: B must be {n}x{m}, got {}x{m}",
        b.nrows()
    );
    assert!(
        q.nrows() == n && q.ncols() == n,
        "Riccati: Q must be {n}x{n}, got {}x{}",
        q.nrows(),
        q.ncols()
    );
    assert!(
        r.nrows() == m && r.ncols() == m,
        "Riccati: R must be {m}x{m}, got {}x{}",
        r.nrows(),
        r.ncols()
    );
    if !(a.is_all_finite() && b.is_all_finite() && q.is_all_finite() && r.is_all_finite()) {
        return Err(RiccatiError::NonFinite);
    }
    let r = sym(r);
    let q = sym(q);
    let r_ev = sym_eigenvalues(r.as_ref());
    let r_min = r_ev.first().copied().unwrap_or(f64::NAN);
    let r_scale = r_ev.iter().fold(0.0, |acc: f64, x| acc.max(x.abs()));
    if r_min.is_nan() || r_min <= PD_RTOL * r_scale {
        return Err(RiccatiError::RNotPositiveDefinite {
            min_eigenvalue: r_min,
        });
    }
    let q_ev = sym_eigenvalues(q.as_ref());
    let q_min = q_ev.first().copied().unwrap_or(f64::NAN);
    let q_scale = q_ev.iter().fold(0.0, |acc: f64, x| acc.max(x.abs()));
    if q_min.is_nan() || q_min < -PSD_RTOL * q_scale {
        return Err(RiccatiError::QNotPositiveSemidefinite {
            min_eigenvalue: q_min,
        });
    }
    pbh(a, b, domain).map_err(|(re, im)| RiccatiError::NotStabilizable { re, im })?;
    let q_half = psd_sqrt(q.as_ref());
    pbh(a.transpose(), q_half.as_ref(), domain)
        .map_err(|(re, im)| RiccatiError::NotDetectable { re, im })?;
    let llt = r
        .llt(Side::Lower)
        .map_err(|_| RiccatiError::RNotPositiveDefinite {
            min_eigenvalue: r_min,
        })?;
    let rinv_bt = llt.solve(b.transpose());
    Ok(Checked { q, r, rinv_bt })
}

fn relative(res: MatRef<'_, f64>, x: MatRef<'_, f64>) -> f64 {
    let r = fro(res) / fro(x).max(1.0);
    if r.is_nan() {
        f64::INFINITY
    } else {
        r
    }
}

/// `AᵀX + XA - XGX + Q`.
fn care_residual(
    a: MatRef<'_, f64>,
    g: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    x: MatRef<'_, f64>,
) -> Mat<f64> {
    let xa = x * a;
    let gx = g * x;
    sym((xa.transpose() + &xa - x * &gx + q).as_ref())
}

/// Sign function of the Hamiltonian `H = [[A, -G], [-Q, -Aᵀ]]`, iterated in Byers'
/// symmetric form `W = J H` (J the symplectic unit) so that the iterates keep the
/// Hamiltonian structure exactly (W symmetrised every step). Returns `(sign(H), iterations)`.
fn hamiltonian_sign(
    a: MatRef<'_, f64>,
    g: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
) -> Option<(Mat<f64>, usize)> {
    let n = a.nrows();
    let nn = 2 * n;
    // W = J H = [[-Q, -Aᵀ], [-A, G]].
    let mut w = Mat::from_fn(nn, nn, |i, j| match (i < n, j < n) {
        (true, true) => -q[(i, j)],
        (true, false) => -a[(j - n, i)],
        (false, true) => -a[(i - n, j)],
        (false, false) => g[(i - n, j - n)],
    });
    let mut scaling = true;
    let mut prev_change = f64::INFINITY;
    let mut iterations = 0;
    for _ in 0..SIGN_MAX_ITER {
        iterations += 1;
        // det J = 1, so det W = det H and the determinant scaling can use W.
        let (winv, logdet) = inv_logdet(w.as_ref())?;
        let c = if scaling {
            (logdet / nn as f64).exp()
        } else {
            1.0
        };
        // J W⁻¹ J = [[-M22, M21], [M12, -M11]] with M = W⁻¹.
        let next = Mat::from_fn(nn, nn, |i, j| {
            let jmj = match (i < n, j < n) {
                (true, true) => -winv[(i + n, j + n)],
                (true, false) => winv[(i + n, j - n)],
                (false, true) => winv[(i - n, j + n)],
                (false, false) => -winv[(i - n, j - n)],
            };
            0.5 * (w[(i, j)] / c + c * jmj)
        });
        let next = sym(next.as_ref());
        let change = norm1((&next - &w).as_ref()) / norm1(next.as_ref());
        w = next;
        if !change.is_finite() {
            return None;
        }
        // Scaling speeds up the start but spoils the final quadratic convergence.
        if change < 1e-2 {
            scaling = false;
        }
        if change <= 1e-14 || (change < 1e-8 && change >= prev_change) {
            break;
        }
        prev_change = change;
    }
    // sign(H) = J⁻¹ W = [[-W21, -W22], [W11, W12]].
    let s = Mat::from_fn(
        nn,
        nn,
        |i, j| {
            if i < n {
                -w[(i + n, j)]
            } else {
                w[(i - n, j)]
            }
        },
    );
    Some((s, iterations))
}

/// Solves the Lyapunov equation `Fᵀ D + D F + C = 0` for Hurwitz F with the sign-function
/// iteration of Roberts (1971) on `[[F, 0], [C, -Fᵀ]]`, with determinant scaling. `None`
/// if F is not Hurwitz (the iteration then does not tend to -I) or breaks down.
fn lyap_sign(f: MatRef<'_, f64>, c: MatRef<'_, f64>) -> Option<Mat<f64>> {
    let n = f.nrows();
    let mut p = f.to_owned();
    let mut e = sym(c);
    let mut scaling = true;
    let mut prev_change = f64::INFINITY;
    for _ in 0..SIGN_MAX_ITER {
        let (pinv, logdet) = inv_logdet(p.as_ref())?;
        let cs = if scaling {
            (logdet / n as f64).exp()
        } else {
            1.0
        };
        let p_next = (&p * (1.0 / cs) + &pinv * cs) * 0.5;
        let e_next = (&e * (1.0 / cs) + pinv.transpose() * &e * &pinv * cs) * 0.5;
        let change = norm1((&p_next - &p).as_ref()) / norm1(p_next.as_ref());
        p = p_next;
        e = sym(e_next.as_ref());
        if !change.is_finite() || !e.is_all_finite() {
            return None;
        }
        if change < 1e-2 {
            scaling = false;
        }
        if change <= 1e-14 || (change < 1e-8 && change >= prev_change) {
            break;
        }
        prev_change = change;
    }
    // sign([[F,0],[C,-Fᵀ]]) = [[-I,0],[E,I]] only for Hurwitz F.
    let off = norm1((&p + Mat::<f64>::identity(n, n)).as_ref());
    (off < 1e-6).then(|| e * 0.5)
}

/// Solves the Stein equation `Fᵀ D F - D + C = 0` for Schur-stable F by squared Smith
/// iteration `D = Σ (Fᵀ)^k C F^k`, which converges like ρ(F)^(2^k).
fn stein_smith(f: MatRef<'_, f64>, c: MatRef<'_, f64>) -> Option<Mat<f64>> {
    let mut fk = f.to_owned();
    let mut d = sym(c);
    for _ in 0..DOUBLING_MAX_ITER {
        let inc = fk.transpose() * &d * &fk;
        d = sym((&d + &inc).as_ref());
        fk = &fk * &fk;
        if !d.is_all_finite() {
            return None;
        }
        if fro(inc.as_ref()) <= 1e-17 * fro(d.as_ref()) || fro(fk.as_ref()) < 1e-18 {
            return Some(d);
        }
    }
    None
}

/// Continuous algebraic Riccati equation `AᵀX + XA - X B R⁻¹ Bᵀ X + Q = 0`, stabilizing
/// solution, with the LQR gain `K = R⁻¹ Bᵀ X` (`A - B K` Hurwitz).
///
/// Only the symmetric parts of Q and R are used. Checked first, in this order: finiteness
/// ([`RiccatiError::NonFinite`]), R positive definite, Q positive semidefinite (relative
/// tolerances), (A, B) stabilizable, (A, Q^{1/2}) detectable (see [`check_stabilizable`]).
///
/// faer has no Riccati solver; this one uses the matrix sign function of the Hamiltonian
/// (balanced so that the G and Q blocks have equal norm, determinant scaling,
/// structure-preserving symmetric form), X from the least-squares system
/// `[S12; S22 + I] X = -[S11 + I; S21]` of the sign's blocks, then Newton-Kleinman
/// refinement in correction form as long as it lowers the residual. The Lyapunov equations
/// of the Newton steps are solved by a sign iteration too, O(n^3) per step: faer exposes no
/// real Schur form for Bartels-Stewart, and the Kronecker form would be a 4096 x 4096 LU at
/// 64 states. Fails with [`RiccatiError::NotConverged`] only if the
/// relative residual stays above 1e-6 or `A - B K` is not Hurwitz.
///
/// # Panics
/// If the dimensions are inconsistent (A n x n, B n x m, Q n x n, R m x m) or n or m is 0.
pub fn care(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    r: MatRef<'_, f64>,
) -> Result<RiccatiSolution, RiccatiError> {
    let n = a.nrows();
    let Checked { q, rinv_bt, .. } = validate(a, b, q, r, TimeDomain::Continuous)?;
    let g = sym((b * &rinv_bt).as_ref());

    // Balance X = α X̃: the Hamiltonian of (A, αG, Q/α) has equal-norm off-diagonal blocks,
    // which matters for badly scaled problems such as the observer with V = 1e-8 I.
    let (gn, qn) = (fro(g.as_ref()), fro(q.as_ref()));
    let alpha = if gn > 0.0 && qn > 0.0 {
        (qn / gn).sqrt()
    } else {
        1.0
    };
    let g_s = &g * alpha;
    let q_s = &q * (1.0 / alpha);
    let not_converged = |iterations| RiccatiError::NotConverged {
        iterations,
        residual: f64::INFINITY,
    };
    let (s, mut iterations) =
        hamiltonian_sign(a, g_s.as_ref(), q_s.as_ref()).ok_or(not_converged(0))?;
    let lhs = Mat::from_fn(2 * n, n, |i, j| {
        let diag = if i == j + n { 1.0 } else { 0.0 };
        s[(i, j + n)] + diag
    });
    let rhs = Mat::from_fn(2 * n, n, |i, j| {
        let diag = if i == j { 1.0 } else { 0.0 };
        -(s[(i, j)] + diag)
    });
    let x_s = lhs.qr().solve_lstsq(&rhs);
    let mut x = sym((x_s * alpha).as_ref());
    if !x.is_all_finite() {
        return Err(not_converged(iterations));
    }

    let mut res = care_residual(a, g.as_ref(), q.as_ref(), x.as_ref());
    let mut rel = relative(res.as_ref(), x.as_ref());
    for _ in 0..NEWTON_MAX_ITER {
        // Keep refining below RESIDUAL_GOOD while it pays: a step costs ~20 n^3 flops.
        if rel < 1e-15 {
            break;
        }
        let f = a - &g * &x;
        let Some(d) = lyap_sign(f.as_ref(), res.as_ref()) else {
            break;
        };
        let x_new = sym((&x + &d).as_ref());
        let res_new = care_residual(a, g.as_ref(), q.as_ref(), x_new.as_ref());
        let rel_new = relative(res_new.as_ref(), x_new.as_ref());
        // Accept only improvements: at the rounding floor Newton just jitters.
        // (`relative` maps NaN to infinity, so this also rejects a broken step.)
        if rel_new >= rel {
            break;
        }
        let gain = rel / rel_new;
        x = x_new;
        res = res_new;
        rel = rel_new;
        iterations += 1;
        if rel < RESIDUAL_GOOD && gain < 4.0 {
            break;
        }
    }
    let k = &rinv_bt * &x;
    let stable = spectral_abscissa((a - b * &k).as_ref()) < 0.0;
    if rel > RESIDUAL_BAD || !stable {
        return Err(RiccatiError::NotConverged {
            iterations,
            residual: rel,
        });
    }
    Ok(RiccatiSolution {
        X: x,
        K: k,
        iterations,
        residual: rel,
    })
}

/// `(R + BᵀXB)⁻¹ BᵀXA` and the residual `AᵀXA - X - AᵀXB K + Q`.
fn dare_gain_residual(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    r: MatRef<'_, f64>,
    x: MatRef<'_, f64>,
) -> (Mat<f64>, Mat<f64>) {
    let xa = x * a;
    let xb = x * b;
    let s = r + b.transpose() * &xb;
    let k = s.partial_piv_lu().solve(b.transpose() * &xa);
    let res = a.transpose() * &xa - x - (xb.transpose() * a).transpose() * &k + q;
    (k, sym(res.as_ref()))
}

/// Discrete algebraic Riccati equation
/// `X = AᵀXA - AᵀXB (R + BᵀXB)⁻¹ BᵀXA + Q`, stabilizing solution, with the LQR gain
/// `K = (R + BᵀXB)⁻¹ BᵀXA` (`A - B K` Schur stable).
///
/// Same input checks as [`care`] (discrete-time stabilizability/detectability). faer has
/// no Riccati solver; this one uses the structure-preserving doubling algorithm (SDA) on
/// `(A, B R⁻¹ Bᵀ, Q)`, symmetrising every iterate, then Newton-Hewer refinement (Stein
/// equations by squared Smith iteration) as long as it lowers the residual. Fails with
/// [`RiccatiError::NotConverged`] only if the relative residual stays above 1e-6 or
/// `A - B K` is not Schur stable.
///
/// # Panics
/// If the dimensions are inconsistent (A n x n, B n x m, Q n x n, R m x m) or n or m is 0.
pub fn dare(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    q: MatRef<'_, f64>,
    r: MatRef<'_, f64>,
) -> Result<RiccatiSolution, RiccatiError> {
    let n = a.nrows();
    let Checked { q, r, rinv_bt } = validate(a, b, q, r, TimeDomain::Discrete)?;
    let ident = Mat::<f64>::identity(n, n);

    // SDA: A_{k+1} = A_k W⁻¹ A_k, G_{k+1} = G_k + A_k W⁻¹ G_k A_kᵀ,
    // H_{k+1} = H_k + A_kᵀ H_k W⁻¹ A_k, W = I + G_k H_k; H_k -> X quadratically.
    let mut ak = a.to_owned();
    let mut gk = sym((b * &rinv_bt).as_ref());
    let mut hk = q.clone();
    let mut iterations = 0;
    let mut prev_change = f64::INFINITY;
    for _ in 0..DOUBLING_MAX_ITER {
        iterations += 1;
        let w = &ident + &gk * &hk;
        let lu = w.partial_piv_lu();
        let w_a = lu.solve(&ak);
        let w_g = lu.solve(&gk);
        let h_next = sym((&hk + ak.transpose() * &hk * &w_a).as_ref());
        gk = sym((&gk + &ak * &w_g * ak.transpose()).as_ref());
        ak = &ak * &w_a;
        let change = fro((&h_next - &hk).as_ref()) / fro(h_next.as_ref()).max(f64::MIN_POSITIVE);
        hk = h_next;
        if !change.is_finite() || !hk.is_all_finite() {
            return Err(RiccatiError::NotConverged {
                iterations,
                residual: f64::INFINITY,
            });
        }
        if change <= 1e-15 || (change < 1e-9 && change >= prev_change) {
            break;
        }
        prev_change = change;
    }

    let mut x = hk;
    let (mut k, mut res) = dare_gain_residual(a, b, q.as_ref(), r.as_ref(), x.as_ref());
    let mut rel = relative(res.as_ref(), x.as_ref());
    for _ in 0..NEWTON_MAX_ITER {
        if rel < 1e-15 {
            break;
        }
        let f = a - b * &k;
        let Some(d) = stein_smith(f.as_ref(), res.as_ref()) else {
            break;
        };
        let x_new = sym((&x + &d).as_ref());
        let (k_new, res_new) = dare_gain_residual(a, b, q.as_ref(), r.as_ref(), x_new.as_ref());
        let rel_new = relative(res_new.as_ref(), x_new.as_ref());
        // (`relative` maps NaN to infinity, so this also rejects a broken step.)
        if rel_new >= rel {
            break;
        }
        let gain = rel / rel_new;
        x = x_new;
        k = k_new;
        res = res_new;
        rel = rel_new;
        iterations += 1;
        if rel < RESIDUAL_GOOD && gain < 4.0 {
            break;
        }
    }
    let stable = spectral_radius((a - b * &k).as_ref()) < 1.0;
    if rel > RESIDUAL_BAD || !stable {
        return Err(RiccatiError::NotConverged {
            iterations,
            residual: rel,
        });
    }
    Ok(RiccatiSolution {
        X: x,
        K: k,
        iterations,
        residual: rel,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn max_abs(m: MatRef<'_, f64>) -> f64 {
        m.norm_max()
    }

    /// Seeded random system: A with some unstable modes, singular PSD Q, PD R.
    fn random_system(seed: u64, n: usize, m: usize) -> (Mat<f64>, Mat<f64>, Mat<f64>, Mat<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut u = |r: usize, c: usize| Mat::from_fn(r, c, |_, _| rng.gen_range(-1.0..1.0));
        let a = u(n, n) * (2.0 / (n as f64).sqrt()) + Mat::<f64>::identity(n, n) * 0.3;
        let b = u(n, m);
        let cq = u(n / 2, n);
        let q = cq.transpose() * &cq;
        let nr = u(m, m);
        let r = &nr * nr.transpose() + Mat::<f64>::identity(m, m);
        (a, b, q, r)
    }

    #[test]
    fn expm_undamped_spring() {
        for (w, t) in [(1.0, 0.3), (7.0, 2.5), (80.0, 1.3), (0.01, 10.0)] {
            let a = Mat::from_fn(2, 2, |i, j| match (i, j) {
                (0, 1) => t,
                (1, 0) => -w * w * t,
                _ => 0.0,
            });
            let e = expm(a.as_ref());
            let (s, c) = (w * t).sin_cos();
            let want = [[c, s / w], [-w * s, c]];
            for i in 0..2 {
                for j in 0..2 {
                    let err = (e[(i, j)] - want[i][j]).abs();
                    assert!(
                        err <= 1e-12 * (1.0 + want[i][j].abs()),
                        "w={w} t={t} ({i},{j}): {err}"
                    );
                }
            }
        }
    }

    #[test]
    fn expm_zero_is_identity() {
        let e = expm(Mat::<f64>::zeros(5, 5).as_ref());
        assert_eq!(max_abs((e - Mat::<f64>::identity(5, 5)).as_ref()), 0.0);
    }

    #[test]
    fn expm_diagonal_and_nilpotent() {
        let d = Mat::from_fn(
            3,
            3,
            |i, j| if i == j { [-30.0, 0.5, 12.0][i] } else { 0.0 },
        );
        let e = expm(d.as_ref());
        for i in 0..3 {
            let want = d[(i, i)].exp();
            assert!((e[(i, i)] - want).abs() <= 1e-13 * want, "{i}");
        }
        // exp of a nilpotent Jordan block is a finite series.
        let nmat = Mat::from_fn(3, 3, |i, j| if j == i + 1 { 2.0 } else { 0.0 });
        let e = expm(nmat.as_ref());
        assert!((e[(0, 2)] - 2.0).abs() < 1e-14 && (e[(0, 1)] - 2.0).abs() < 1e-14);
    }

    #[test]
    fn zoh_scalar_integrator() {
        let (ad, bd) = zoh(
            Mat::<f64>::zeros(1, 1).as_ref(),
            Mat::<f64>::full(1, 1, 2.0).as_ref(),
            0.1,
        );
        assert!((ad[(0, 0)] - 1.0).abs() < 1e-15);
        assert!((bd[(0, 0)] - 0.2).abs() < 1e-15);
        // Double integrator: Bd = [dt²/2; dt].
        let a = Mat::from_fn(2, 2, |i, j| if (i, j) == (0, 1) { 1.0 } else { 0.0 });
        let b = Mat::from_fn(2, 1, |i, _| i as f64);
        let (ad, bd) = zoh(a.as_ref(), b.as_ref(), 0.01);
        assert!((ad[(0, 1)] - 0.01).abs() < 1e-16);
        assert!((bd[(0, 0)] - 5e-5).abs() < 1e-18 && (bd[(1, 0)] - 0.01).abs() < 1e-16);
    }

    #[test]
    fn spectra_and_sqrt() {
        let a = Mat::from_fn(2, 2, |i, j| [[0.0, 1.0], [-4.0, -0.2]][i][j]);
        assert!((spectral_abscissa(a.as_ref()) + 0.1).abs() < 1e-14);
        assert!((spectral_radius(a.as_ref()) - 2.0).abs() < 1e-14);
        let ev =
            sym_eigenvalues(Mat::from_fn(2, 2, |i, j| [[2.0, 1.0], [1.0, 2.0]][i][j]).as_ref());
        assert!((ev[0] - 1.0).abs() < 1e-14 && (ev[1] - 3.0).abs() < 1e-14);
        let q = Mat::from_fn(3, 3, |i, j| {
            [[4.0, 2.0, 0.0], [2.0, 2.0, 0.0], [0.0, 0.0, 0.0]][i][j]
        });
        let s = psd_sqrt(q.as_ref());
        assert!(max_abs((&s * &s - &q).as_ref()) < 1e-14);
        assert!(spectral_abscissa(Mat::full(2, 2, f64::NAN).as_ref()).is_nan());
    }

    #[test]
    fn pbh_tests() {
        let a = Mat::from_fn(2, 2, |i, j| if i == j { [1.0, -1.0][i] } else { 0.0 });
        let b = Mat::from_fn(2, 1, |i, _| i as f64);
        let (re, im) =
            check_stabilizable(a.as_ref(), b.as_ref(), TimeDomain::Continuous).unwrap_err();
        assert!((re - 1.0).abs() < 1e-12 && im == 0.0);
        // The uncontrollable mode at 1 is stable in neither domain, but -1 is on the unit
        // circle: with B = [1; 0] it is fine in continuous time, not in discrete time.
        let b2 = Mat::from_fn(2, 1, |i, _| 1.0 - i as f64);
        assert!(check_stabilizable(a.as_ref(), b2.as_ref(), TimeDomain::Continuous).is_ok());
        let (re, _) =
            check_stabilizable(a.as_ref(), b2.as_ref(), TimeDomain::Discrete).unwrap_err();
        assert!((re + 1.0).abs() < 1e-12);
        assert!(check_detectable(a.as_ref(), b2.transpose(), TimeDomain::Continuous).is_ok());
    }

    fn check_care(a: &Mat<f64>, b: &Mat<f64>, q: &Mat<f64>, r: &Mat<f64>) -> RiccatiSolution {
        let sol = care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        assert!(sol.residual < 1e-9, "CARE residual {}", sol.residual);
        let g = b * r.partial_piv_lu().solve(b.transpose());
        let res = care_residual(a.as_ref(), g.as_ref(), q.as_ref(), sol.X.as_ref());
        assert!(relative(res.as_ref(), sol.X.as_ref()) < 1e-9);
        assert!(spectral_abscissa((a - b * &sol.K).as_ref()) < 0.0);
        assert!(sym_eigenvalues(sol.X.as_ref())[0] > -1e-9 * fro(sol.X.as_ref()));
        sol
    }

    fn check_dare(a: &Mat<f64>, b: &Mat<f64>, q: &Mat<f64>, r: &Mat<f64>) -> RiccatiSolution {
        let sol = dare(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        assert!(sol.residual < 1e-9, "DARE residual {}", sol.residual);
        let (_, res) = dare_gain_residual(
            a.as_ref(),
            b.as_ref(),
            q.as_ref(),
            r.as_ref(),
            sol.X.as_ref(),
        );
        assert!(relative(res.as_ref(), sol.X.as_ref()) < 1e-9);
        assert!(spectral_radius((a - b * &sol.K).as_ref()) < 1.0);
        sol
    }

    #[test]
    fn care_random_systems() {
        // About n/4 inputs: random systems with far fewer inputs (say 24 states, 2 inputs)
        // are nearly uncontrollable, with ||X|| ~ 1e9 and residuals at the rounding floor
        // of ~1e-8 (SciPy included), which says nothing about the solver.
        for (seed, n, m) in [
            (1, 8, 2),
            (2, 16, 4),
            (3, 24, 6),
            (4, 8, 3),
            (5, 16, 5),
            (6, 24, 5),
        ] {
            let (a, b, q, r) = random_system(seed, n, m);
            assert!(
                spectral_abscissa(a.as_ref()) > 0.0,
                "want an unstable open loop"
            );
            let sol = check_care(&a, &b, &q, &r);
            assert_eq!(sol.K.nrows(), m);
        }
    }

    #[test]
    fn dare_random_systems() {
        for (seed, n, m) in [(7, 8, 2), (8, 16, 4), (9, 24, 6), (10, 16, 3)] {
            let (a, b, q, r) = random_system(seed, n, m);
            // Both a slow (1 ms) and a coarse sampling, and the raw matrix as a discrete A.
            for dt in [1e-3, 0.1] {
                let (ad, bd) = zoh(a.as_ref(), b.as_ref(), dt);
                check_dare(&ad, &bd, &q, &r);
            }
            check_dare(&a, &b, &q, &r);
        }
    }

    #[test]
    fn care_matches_scalar_closed_form() {
        // a x + x a - x² b²/r + q = 0  =>  x = r (a + sqrt(a² + b² q / r)) / b².
        let (a, b, q, r) = (0.7, 2.0, 3.0, 0.5);
        let m = |v: f64| Mat::full(1, 1, v);
        let sol = care(m(a).as_ref(), m(b).as_ref(), m(q).as_ref(), m(r).as_ref()).unwrap();
        let x = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
        assert!((sol.X[(0, 0)] - x).abs() < 1e-13 * x);
        assert!((sol.K[(0, 0)] - b * x / r).abs() < 1e-12);
    }

    #[test]
    fn riccati_zero_weight_on_stable_plant() {
        // Q = 0 with Hurwitz / Schur-stable A: detectable, and X = 0, K = 0 is optimal.
        let a = Mat::from_fn(2, 2, |i, j| [[-1.0, 3.0], [0.0, -0.5]][i][j]);
        let b = Mat::from_fn(2, 1, |i, _| 1.0 + i as f64);
        let (z, r) = (Mat::<f64>::zeros(2, 2), Mat::<f64>::identity(1, 1));
        let sol = care(a.as_ref(), b.as_ref(), z.as_ref(), r.as_ref()).unwrap();
        assert!(max_abs(sol.X.as_ref()) < 1e-14 && max_abs(sol.K.as_ref()) < 1e-14);
        let ad = &a * 0.5;
        let sol = dare(ad.as_ref(), b.as_ref(), z.as_ref(), r.as_ref()).unwrap();
        assert!(max_abs(sol.X.as_ref()) < 1e-14 && max_abs(sol.K.as_ref()) < 1e-14);
    }

    #[test]
    fn riccati_errors() {
        let a = Mat::from_fn(2, 2, |i, j| if i == j { [1.0, -1.0][i] } else { 0.0 });
        let b2 = Mat::<f64>::identity(2, 2);
        let q = Mat::<f64>::identity(2, 2);
        let r_bad = Mat::from_fn(2, 2, |i, j| if i == j { [1.0, -1.0][i] } else { 0.0 });
        for solve in [care, dare] {
            match solve(a.as_ref(), b2.as_ref(), q.as_ref(), r_bad.as_ref()) {
                Err(RiccatiError::RNotPositiveDefinite { min_eigenvalue }) => {
                    assert!((min_eigenvalue + 1.0).abs() < 1e-14)
                }
                other => panic!("{other:?}"),
            }
        }
        let b = Mat::from_fn(2, 1, |i, _| i as f64);
        let r1 = Mat::<f64>::identity(1, 1);
        match care(a.as_ref(), b.as_ref(), q.as_ref(), r1.as_ref()) {
            Err(RiccatiError::NotStabilizable { re, im }) => {
                assert!((re - 1.0).abs() < 1e-12 && im == 0.0)
            }
            other => panic!("{other:?}"),
        }
        let a_unst = Mat::from_fn(2, 2, |i, j| [[0.5, 1.0], [0.0, 2.0]][i][j]);
        let z = Mat::<f64>::zeros(2, 2);
        let e = care(a_unst.as_ref(), b2.as_ref(), z.as_ref(), b2.as_ref()).unwrap_err();
        assert!(
            matches!(e, RiccatiError::NotDetectable { re, .. } if re > 0.4),
            "{e:?}"
        );
        let e = dare(a_unst.as_ref(), b2.as_ref(), z.as_ref(), b2.as_ref()).unwrap_err();
        assert!(matches!(e, RiccatiError::NotDetectable { .. }), "{e:?}");
        let q_bad = Mat::from_fn(2, 2, |i, j| if i == j { [1.0, -0.5][i] } else { 0.0 });
        let e = care(a_unst.as_ref(), b2.as_ref(), q_bad.as_ref(), b2.as_ref()).unwrap_err();
        assert_eq!(
            e,
            RiccatiError::QNotPositiveSemidefinite {
                min_eigenvalue: -0.5
            }
        );
        let mut a_nan = a_unst.clone();
        a_nan[(0, 1)] = f64::NAN;
        let e = dare(a_nan.as_ref(), b2.as_ref(), q.as_ref(), b2.as_ref()).unwrap_err();
        assert_eq!(e, RiccatiError::NonFinite);
        // Messages name the failure and the number.
        let msg = RiccatiError::NotStabilizable { re: 1.0, im: 0.0 }.to_string();
        assert!(msg.contains("stabilizable") && msg.contains('1'), "{msg}");
    }

    /// Design time for the largest system of the project (64 states, 16 inputs).
    #[test]
    fn design_64_states_converges() {
        let (a, b, q, r) = random_system(64, 64, 16);
        let t0 = std::time::Instant::now();
        let c = check_care(&a, &b, &q, &r);
        let t_care = t0.elapsed();
        let (ad, bd) = zoh(a.as_ref(), b.as_ref(), 1e-3);
        let t1 = std::time::Instant::now();
        let d = check_dare(&ad, &bd, &q, &r);
        let t_dare = t1.elapsed();
        eprintln!(
            "n=64 m=16: care {t_care:?} (res {:.1e}, {} it), dare {t_dare:?} (res {:.1e}, {} it)",
            c.residual, c.iterations, d.residual, d.iterations
        );
    }
}
