//! Spong model of an n-link planar flexible-joint arm, eq. (1)-(5).
//!
//! $$M(q_L)\ddot q_L + b(q_L,\dot q_L) + h(q_L) + K(q_L - q_a) = f_{dis,1},\qquad
//!   J\ddot q_a + K(q_a - q_L) = u + f_{dis,2},\qquad J = N^2 J_m.$$
//!
//! Joint angles `q_L` are relative (joint i measured from link i-1); the absolute angle of
//! link i is θ_i = q_L1 + ... + q_Li, i.e. θ = A q_L with the lower-triangular ones matrix A of
//! eq. (5). In absolute angles the kinetic energy is ½ Σ H_ab cos(θ_a − θ_b) θ̇_a θ̇_b with
//! constants H_ab, which is exactly the paper's decomposition M = B M̄ A (B = Aᵀ), with
//! M̄_ab = H_ab cos(θ_a − θ_b), `M_i = 2 H_ii` and `X^j_i = 2 H_{j+i, j}` (eq. 4).
//! The same constants give b = Aᵀ c with c_a = Σ_b H_ab sin(θ_a − θ_b) θ̇_b², and gravity
//! (along −y of the arm plane) h = Aᵀ [g G_a cos θ_a] with G_a = m_a L_ca + (Σ_{i>a} m_i + m_p) L_a.
//!
//! Everything per call is allocation-free on fixed-capacity arrays; `n` ≤ [`MAX_LINKS`].

use crate::config::ArmParams;
use crate::MAX_STATES;
use shared_types::MAX_LINKS;

/// Fixed-capacity n x n matrix (row-major), big enough for any supported arm.
pub type SmallMat = [[f64; MAX_LINKS]; MAX_LINKS];

/// cos θ_a and sin θ_a of the absolute link angles, shared by M, b and h of one state.
struct Trig {
    c: [f64; MAX_LINKS],
    s: [f64; MAX_LINKS],
}

/// Constant coefficients of one arm (nominal or actual).
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    n: usize,
    /// H_ab of the module docs (symmetric).
    H: SmallMat,
    /// Gravity coefficients g·G_a [N m].
    gG: [f64; MAX_LINKS],
    /// Joint stiffness k_i [N m/rad].
    k: [f64; MAX_LINKS],
    /// Joint-side motor inertia J_i = N_i² J_mi [kg m²].
    J: [f64; MAX_LINKS],
    /// Gear ratios N_i.
    gear: [f64; MAX_LINKS],
}

impl ArmModel {
    /// Builds the constant coefficients from validated parameters.
    ///
    /// # Panics
    /// If `p.n_links` is 0 or above [`MAX_LINKS`] or an array is shorter than n
    /// (`Scenario::validate` rules both out).
    #[track_caller]
    pub fn new(p: &ArmParams) -> Self {
        let n = p.n_links;
        assert!((1..=MAX_LINKS).contains(&n), "n_links = {n} out of range");
        let m = &p.link_mass_kg;
        let l = &p.link_length_m;
        let lc = &p.link_com_m;
        // Mass carried beyond link a: links a+1.. plus the payload.
        let mut beyond = [0.0; MAX_LINKS];
        let mut acc = p.payload_mass_kg;
        for a in (0..n).rev() {
            beyond[a] = acc;
            acc += m[a];
        }
        let mut H = [[0.0; MAX_LINKS]; MAX_LINKS];
        let mut gG = [0.0; MAX_LINKS];
        for a in 0..n {
            H[a][a] = p.link_inertia_kgm2[a] + m[a] * lc[a] * lc[a] + beyond[a] * l[a] * l[a];
            for b in a + 1..n {
                // Body b contributes m_b L_a L_cb, bodies beyond b (and payload) m L_a L_b.
                let v = m[b] * l[a] * lc[b] + beyond[b] * l[a] * l[b];
                H[a][b] = v;
                H[b][a] = v;
            }
            gG[a] = p.gravity_m_s2 * (m[a] * lc[a] + beyond[a] * l[a]);
        }
        let mut k = [0.0; MAX_LINKS];
        let mut J = [0.0; MAX_LINKS];
        let mut gear = [0.0; MAX_LINKS];
        for i in 0..n {
            k[i] = p.joint_stiffness_nm_rad[i];
            gear[i] = p.gear_ratio[i];
            J[i] = gear[i] * gear[i] * p.motor_inertia_kgm2[i];
        }
        Self {
            n,
            H,
            gG,
            k,
            J,
            gear,
        }
    }

    /// Number of links n.
    #[inline]
    pub fn n(&self) -> usize {
        self.n
    }

    /// Joint stiffness k_i [N m/rad].
    #[inline]
    pub fn stiffness(&self) -> &[f64] {
        &self.k[..self.n]
    }

    /// Joint-side motor inertias J_i = N_i² J_mi [kg m²].
    #[inline]
    pub fn motor_inertia(&self) -> &[f64] {
        &self.J[..self.n]
    }

    /// Gear ratios N_i.
    #[inline]
    pub fn gear_ratio(&self) -> &[f64] {
        &self.gear[..self.n]
    }

    /// Diagonal constant M_i of M̄ in eq. (4) (1-based i), M_i = 2 H_ii.
    pub fn m_coeff(&self, i: usize) -> f64 {
        2.0 * self.H[i - 1][i - 1]
    }

    /// Constant X^j_i of eq. (4) (1-based, i ≥ 1, i + j ≤ n): coefficient of C_{j+1, j+i} in
    /// entry (row j+i, column j) of 2 M̄.
    ///
    /// # Panics
    /// If the indices are outside the lower triangle.
    #[track_caller]
    pub fn x_coeff(&self, i: usize, j: usize) -> f64 {
        assert!(
            i >= 1 && j >= 1 && i + j <= self.n,
            "X^{j}_{i} undefined for n = {}",
            self.n
        );
        2.0 * self.H[j + i - 1][j - 1]
    }

    /// Absolute angles' cos/sin: θ_a = Σ_{i≤a} q_i.
    #[inline]
    fn abs_trig(&self, q_l: &[f64]) -> Trig {
        let mut t = Trig {
            c: [0.0; MAX_LINKS],
            s: [0.0; MAX_LINKS],
        };
        let mut theta = 0.0;
        for a in 0..self.n {
            theta += q_l[a];
            let (sa, ca) = theta.sin_cos();
            t.s[a] = sa;
            t.c[a] = ca;
        }
        t
    }

    /// M̄(q_L) of eq. (4) (including its factor ½) into `out[..n][..n]`.
    pub fn mbar(&self, q_l: &[f64], out: &mut SmallMat) {
        self.mbar_at(&self.abs_trig(q_l), out);
    }

    #[inline]
    fn mbar_at(&self, t: &Trig, out: &mut SmallMat) {
        let (c, s) = (&t.c, &t.s);
        for a in 0..self.n {
            for b in 0..self.n {
                // cos(θa − θb) by the addition theorem: no trig per pair.
                out[a][b] = self.H[a][b] * (c[a] * c[b] + s[a] * s[b]);
            }
        }
    }

    /// Inertia matrix M(q_L) = Aᵀ M̄ A, eq. (3), into `out[..n][..n]`.
    pub fn mass_matrix(&self, q_l: &[f64], out: &mut SmallMat) {
        self.mass_matrix_at(&self.abs_trig(q_l), out);
    }

    /// [`Self::mass_matrix`] from the angles' trig, built in `out` itself: the cycle's
    /// working set stays a few cache lines (it starts cold after the core idled).
    #[inline]
    fn mass_matrix_at(&self, t: &Trig, out: &mut SmallMat) {
        let n = self.n;
        self.mbar_at(t, out);
        // (M̄ A)_{a,k} = Σ_{b≥k} M̄_ab: suffix sums along rows.
        for row in out.iter_mut().take(n) {
            for k in (0..n - 1).rev() {
                row[k] += row[k + 1];
            }
        }
        // M_{j,k} = Σ_{a≥j} (M̄ A)_{a,k}: suffix sums along columns.
        for k in 0..n {
            let mut acc = 0.0;
            for j in (0..n).rev() {
                acc += out[j][k];
                out[j][k] = acc;
            }
        }
    }

    /// Coriolis and centrifugal vector b(q_L, q̇_L) of eq. (1) into `out[..n]`.
    pub fn coriolis(&self, q_l: &[f64], dq_l: &[f64], out: &mut [f64]) {
        self.coriolis_at(&self.abs_trig(q_l), dq_l, out);
    }

    #[inline]
    fn coriolis_at(&self, t: &Trig, dq_l: &[f64], out: &mut [f64]) {
        let n = self.n;
        let (c, s) = (&t.c, &t.s);
        let mut w2 = [0.0; MAX_LINKS];
        let mut w = 0.0;
        for b in 0..n {
            w += dq_l[b];
            w2[b] = w * w;
        }
        let mut acc = 0.0;
        for a in (0..n).rev() {
            let mut ca = 0.0;
            for b in 0..n {
                // sin(θa − θb) = sa cb − ca sb
                ca += self.H[a][b] * (s[a] * c[b] - c[a] * s[b]) * w2[b];
            }
            acc += ca;
            out[a] = acc;
        }
    }

    /// Gravity vector h(q_L) of eq. (1) into `out[..n]`.
    pub fn gravity(&self, q_l: &[f64], out: &mut [f64]) {
        self.gravity_at(&self.abs_trig(q_l), out);
    }

    #[inline]
    fn gravity_at(&self, t: &Trig, out: &mut [f64]) {
        let mut acc = 0.0;
        for a in (0..self.n).rev() {
            acc += self.gG[a] * t.c[a];
            out[a] = acc;
        }
    }

    /// M(q_L), b(q_L, q̇_L) and h(q_L) at once, the angles' trig computed once: `m[..n][..n]`,
    /// `b[..n]`, `h[..n]`. Gives exactly what the three separate calls give.
    pub fn dynamics(
        &self,
        q_l: &[f64],
        dq_l: &[f64],
        m: &mut SmallMat,
        b: &mut [f64],
        h: &mut [f64],
    ) {
        let t = self.abs_trig(q_l);
        self.mass_matrix_at(&t, m);
        self.coriolis_at(&t, dq_l, b);
        self.gravity_at(&t, h);
    }

    /// ∂h/∂q_L into `out[..n][..n]`: −Σ_{a ≥ max(i,j)} g G_a sin θ_a.
    pub fn gravity_jacobian(&self, q_l: &[f64], out: &mut SmallMat) {
        let n = self.n;
        let s = self.abs_trig(q_l).s;
        let mut suffix = [0.0; MAX_LINKS];
        let mut acc = 0.0;
        for a in (0..n).rev() {
            acc += self.gG[a] * s[a];
            suffix[a] = acc;
        }
        for (j, row) in out.iter_mut().enumerate().take(n) {
            for (i, v) in row.iter_mut().enumerate().take(n) {
                *v = -suffix[i.max(j)];
            }
        }
    }

    /// State derivative ẋ = f(x, u, f_dis) in the order of eq. (41):
    /// x = [q_L; q_a; q̇_L; q̇_a] (4n), u (n, joint side), f_dis = [f_dis,1; f_dis,2] (2n).
    pub fn derivative(&self, x: &[f64], u: &[f64], f_dis: &[f64], dx: &mut [f64]) {
        let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
        self.derivative_in(x, u, f_dis, dx, &mut m);
    }

    /// [`Self::derivative`] with the caller's scratch `m` for the mass matrix (overwritten), so
    /// that an integrator does not clear a fresh 16 x 16 matrix at every stage.
    #[inline]
    pub fn derivative_in(
        &self,
        x: &[f64],
        u: &[f64],
        f_dis: &[f64],
        dx: &mut [f64],
        m: &mut SmallMat,
    ) {
        let n = self.n;
        let (q_l, rest) = x.split_at(n);
        let (q_a, rest) = rest.split_at(n);
        let (dq_l, dq_a) = rest.split_at(n);
        let mut rhs = [0.0; MAX_LINKS];
        let mut h = [0.0; MAX_LINKS];
        self.dynamics(q_l, dq_l, m, &mut rhs, &mut h);
        for i in 0..n {
            let spring = self.k[i] * (q_l[i] - q_a[i]);
            rhs[i] = f_dis[i] - rhs[i] - h[i] - spring;
            dx[i] = dq_l[i];
            dx[n + i] = dq_a[i];
            dx[3 * n + i] = (u[i] + f_dis[n + i] + spring) / self.J[i];
        }
        cholesky_solve(n, m, &mut rhs);
        dx[2 * n..3 * n].copy_from_slice(&rhs[..n]);
    }

    /// Total mechanical energy: link kinetic + motor kinetic + spring + gravity potential [J].
    pub fn energy(&self, x: &[f64]) -> f64 {
        let n = self.n;
        let (q_l, rest) = x.split_at(n);
        let (q_a, rest) = rest.split_at(n);
        let (dq_l, dq_a) = rest.split_at(n);
        let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
        self.mass_matrix(q_l, &mut m);
        let mut e = 0.0;
        for i in 0..n {
            for j in 0..n {
                e += 0.5 * dq_l[i] * m[i][j] * dq_l[j];
            }
            e += 0.5 * self.J[i] * dq_a[i] * dq_a[i];
            let d = q_l[i] - q_a[i];
            e += 0.5 * self.k[i] * d * d;
        }
        // Potential: Σ_a g G_a sin θ_a (height of every mass, gravity along −y).
        let mut theta = 0.0;
        for a in 0..n {
            theta += q_l[a];
            e += self.gG[a] * theta.sin();
        }
        e
    }

    /// The static equilibrium at link angles `q_l0` with zero speed: q_a0 = q_L0 + K⁻¹ h(q_L0),
    /// held by u0 = h(q_L0). Writes x0 (4n) and u0 (n).
    pub fn equilibrium(&self, q_l0: &[f64], x0: &mut [f64], u0: &mut [f64]) {
        let n = self.n;
        let mut h = [0.0; MAX_LINKS];
        self.gravity(q_l0, &mut h);
        x0[..4 * n].fill(0.0);
        for i in 0..n {
            x0[i] = q_l0[i];
            x0[n + i] = q_l0[i] + h[i] / self.k[i];
            u0[i] = h[i];
        }
    }
}

/// Solves `m z = rhs` in place for a symmetric positive-definite n x n `m` (`m` is
/// overwritten by its factor, `rhs` by z). Hand-written because faer's dense routines are built
/// for larger matrices and this runs every RK4 stage; see `docs/benchmarks.md`.
///
/// Square-root-free Cholesky (LDLᵀ, unit lower L below the diagonal, D's reciprocals on it):
/// one division per row and no square root. The plain LLᵀ form put a square root and n + 1
/// divisions per row on the stage's dependency chain, a large share of the plant's
/// simulation time per period.
#[inline]
pub fn cholesky_solve(n: usize, m: &mut SmallMat, rhs: &mut [f64; MAX_LINKS]) {
    // d[k] = D_kk; the diagonal of `m` ends up holding 1 / D_kk.
    let mut d = [0.0; MAX_LINKS];
    for j in 0..n {
        // w[k] = L_jk D_kk, so that L_ij = (m_ij − Σ_k L_ik w_k) / D_jj.
        let mut w = [0.0; MAX_LINKS];
        let mut djj = m[j][j];
        for k in 0..j {
            w[k] = m[j][k] * d[k];
            djj -= m[j][k] * w[k];
        }
        d[j] = djj;
        let inv = 1.0 / djj;
        m[j][j] = inv;
        for i in j + 1..n {
            let mut v = m[i][j];
            for k in 0..j {
                v -= m[i][k] * w[k];
            }
            m[i][j] = v * inv;
        }
    }
    for i in 0..n {
        let mut v = rhs[i];
        for k in 0..i {
            v -= m[i][k] * rhs[k];
        }
        rhs[i] = v;
    }
    for i in (0..n).rev() {
        let mut v = rhs[i] * m[i][i];
        for k in i + 1..n {
            v -= m[k][i] * rhs[k];
        }
        rhs[i] = v;
    }
}

/// Solves `a z = rhs` in place for a general n x n `a` by LU with partial pivoting (`a` and
/// `rhs` are overwritten). Hand-written for the same reason as [`cholesky_solve`].
#[inline]
pub fn lu_solve(n: usize, a: &mut SmallMat, rhs: &mut [f64; MAX_LINKS]) {
    for col in 0..n {
        let mut piv = col;
        for r in col + 1..n {
            if a[r][col].abs() > a[piv][col].abs() {
                piv = r;
            }
        }
        if piv != col {
            a.swap(piv, col);
            rhs.swap(piv, col);
        }
        let d = a[col][col];
        for r in col + 1..n {
            let f = a[r][col] / d;
            if f != 0.0 {
                for c in col..n {
                    a[r][c] -= f * a[col][c];
                }
                rhs[r] -= f * rhs[col];
            }
        }
    }
    for i in (0..n).rev() {
        let mut v = rhs[i];
        for k in i + 1..n {
            v -= a[i][k] * rhs[k];
        }
        rhs[i] = v / a[i][i];
    }
}

/// Plant integrator: classical RK4 over one control period split into `substeps` steps, with
/// the torque held (zero-order hold) and the disturbance evaluated at every stage time
/// ([`Rk4::step`]), or with both given per stage time and state ([`Rk4::step_with`]).
#[derive(Debug, Clone)]
pub struct Rk4 {
    n: usize,
    substeps: u32,
    h: f64,
    /// Scratch for the mass matrix of each stage.
    m: SmallMat,
    /// The stages' slopes and state: kept, not cleared per period, so that a step touches
    /// only their first 4n entries (five 64-entry arrays zeroed per period were most of
    /// the step's stack traffic at n = 2).
    k: [[f64; MAX_STATES]; 4],
    tmp: [f64; MAX_STATES],
}

impl Rk4 {
    /// Integrator for one control period `dt` [s] in `substeps` equal steps.
    pub fn new(n: usize, dt: f64, substeps: u32) -> Self {
        Self {
            n,
            substeps,
            h: dt / f64::from(substeps),
            m: [[0.0; MAX_LINKS]; MAX_LINKS],
            k: [[0.0; MAX_STATES]; 4],
            tmp: [0.0; MAX_STATES],
        }
    }

    /// Advances `x` (4n) from time `t` over one period with torque `u` held and disturbance
    /// `dist(t, out)` of the stage time: a function of time only, evaluated once per distinct
    /// stage time.
    pub fn step(
        &mut self,
        model: &ArmModel,
        x: &mut [f64; MAX_STATES],
        t: f64,
        u: &[f64],
        mut dist: impl FnMut(f64, &mut [f64; 2 * MAX_LINKS]),
    ) {
        let n = self.n;
        // RK4 evaluates the two middle stages at the same time, and a substep's last stage at
        // its successor's first (`step_with` computes both alike), and `f` keeps the last
        // value written: a disturbance that depends on time only is evaluated once per
        // distinct time, 2 · substeps + 1 times per period.
        let mut f_time = f64::NAN;
        self.step_with(model, x, t, |ts, _, ua, f| {
            ua[..n].copy_from_slice(&u[..n]);
            if ts.to_bits() != f_time.to_bits() {
                dist(ts, f);
                f_time = ts;
            }
        });
    }

    /// Advances `x` (4n) from time `t` over one period with the inputs given per RK4 stage:
    /// `forcing(ts, xs, u, f)` writes the joint torque `u` (n) and the disturbance `f` (2n)
    /// acting at stage time `ts` and stage state `xs` (4n), e.g. friction, which depends on
    /// the speeds, or a torque that varies within the period.
    pub fn step_with(
        &mut self,
        model: &ArmModel,
        x: &mut [f64; MAX_STATES],
        t: f64,
        mut forcing: impl FnMut(f64, &[f64], &mut [f64; MAX_LINKS], &mut [f64; 2 * MAX_LINKS]),
    ) {
        let (n, ns) = (self.n, 4 * self.n);
        let h = self.h;
        let mut u = [0.0; MAX_LINKS];
        let mut f = [0.0; 2 * MAX_LINKS];
        let [k1, k2, k3, k4] = &mut self.k;
        let tmp = &mut self.tmp;
        for s in 0..self.substeps {
            let ts = t + f64::from(s) * h;
            // The next substep's start, computed as it will compute it: the same bits.
            let t_end = t + f64::from(s + 1) * h;
            forcing(ts, &x[..ns], &mut u, &mut f);
            model.derivative_in(&x[..ns], &u[..n], &f, k1, &mut self.m);
            for i in 0..ns {
                tmp[i] = x[i] + 0.5 * h * k1[i];
            }
            forcing(ts + 0.5 * h, &tmp[..ns], &mut u, &mut f);
            model.derivative_in(&tmp[..ns], &u[..n], &f, k2, &mut self.m);
            for i in 0..ns {
                tmp[i] = x[i] + 0.5 * h * k2[i];
            }
            forcing(ts + 0.5 * h, &tmp[..ns], &mut u, &mut f);
            model.derivative_in(&tmp[..ns], &u[..n], &f, k3, &mut self.m);
            for i in 0..ns {
                tmp[i] = x[i] + h * k3[i];
            }
            forcing(t_end, &tmp[..ns], &mut u, &mut f);
            model.derivative_in(&tmp[..ns], &u[..n], &f, k4, &mut self.m);
            for i in 0..ns {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::Scenario;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn table1() -> ArmParams {
        Scenario::paper_two_link().arm
    }

    /// Eq. (38) written out term by term, for a general two-link arm.
    fn eq38(p: &ArmParams, q: [f64; 2], dq: [f64; 2]) -> ([[f64; 2]; 2], [f64; 2], [f64; 2]) {
        let (m1, m2, mp) = (p.link_mass_kg[0], p.link_mass_kg[1], p.payload_mass_kg);
        let (l1, l2) = (p.link_length_m[0], p.link_length_m[1]);
        let (lc1, lc2) = (p.link_com_m[0], p.link_com_m[1]);
        let (i1, i2) = (p.link_inertia_kgm2[0], p.link_inertia_kgm2[1]);
        let g = p.gravity_m_s2;
        let (c1, c2, s2) = (q[0].cos(), q[1].cos(), q[1].sin());
        let c12 = (q[0] + q[1]).cos();
        let m11 = i1
            + i2
            + m1 * lc1 * lc1
            + m2 * l1 * l1
            + m2 * lc2 * lc2
            + mp * l1 * l1
            + mp * l2 * l2
            + 2.0 * m2 * l1 * lc2 * c2
            + 2.0 * mp * l1 * l2 * c2;
        let m12 = i2 + m2 * lc2 * lc2 + mp * l2 * l2 + m2 * l1 * lc2 * c2 + mp * l1 * l2 * c2;
        let m22 = i2 + m2 * lc2 * lc2 + mp * l2 * l2;
        let b1 = -2.0 * m2 * l1 * lc2 * dq[0] * dq[1] * s2
            - m2 * l1 * lc2 * dq[1] * dq[1] * s2
            - 2.0 * mp * l1 * l2 * dq[0] * dq[1] * s2
            - mp * l1 * l2 * dq[1] * dq[1] * s2;
        let b2 = m2 * l1 * lc2 * dq[0] * dq[0] * s2 + mp * l1 * l2 * dq[0] * dq[0] * s2;
        let h1 = m1 * lc1 * g * c1
            + m2 * l1 * g * c1
            + mp * l1 * g * c1
            + m2 * lc2 * g * c12
            + mp * l2 * g * c12;
        let h2 = m2 * lc2 * g * c12 + mp * l2 * g * c12;
        ([[m11, m12], [m12, m22]], [b1, b2], [h1, h2])
    }

    fn random_two_link(rng: &mut ChaCha8Rng) -> ArmParams {
        let mut p = table1();
        for i in 0..2 {
            p.link_mass_kg[i] = rng.gen_range(0.2..5.0);
            p.link_length_m[i] = rng.gen_range(0.2..3.0);
            p.link_com_m[i] = p.link_length_m[i] * rng.gen_range(0.0..1.0);
            p.link_inertia_kgm2[i] = rng.gen_range(0.0..2.0);
        }
        p.payload_mass_kg = rng.gen_range(0.0..3.0);
        p.gravity_m_s2 = rng.gen_range(0.0..10.0);
        p
    }

    #[test]
    fn two_link_model_equals_eq_38_at_random_states() {
        let mut rng = ChaCha8Rng::seed_from_u64(38);
        for _ in 0..200 {
            let p = random_two_link(&mut rng);
            let model = ArmModel::new(&p);
            let q = [rng.gen_range(-4.0..4.0), rng.gen_range(-4.0..4.0)];
            let dq = [rng.gen_range(-5.0..5.0), rng.gen_range(-5.0..5.0)];
            let (m_ref, b_ref, h_ref) = eq38(&p, q, dq);
            let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
            model.mass_matrix(&q, &mut m);
            let mut b = [0.0; MAX_LINKS];
            let mut h = [0.0; MAX_LINKS];
            model.coriolis(&q, &dq, &mut b);
            model.gravity(&q, &mut h);
            for i in 0..2 {
                for j in 0..2 {
                    assert!((m[i][j] - m_ref[i][j]).abs() < 1e-12 * (1.0 + m_ref[i][j].abs()));
                }
                assert!(
                    (b[i] - b_ref[i]).abs() < 1e-11 * (1.0 + b_ref[i].abs()),
                    "b{i}"
                );
                assert!(
                    (h[i] - h_ref[i]).abs() < 1e-11 * (1.0 + h_ref[i].abs()),
                    "h{i}"
                );
            }
        }
    }

    #[test]
    fn table1_x_coefficient_is_8_as_used_by_eq_40() {
        let model = ArmModel::new(&table1());
        // X^1_1 = 2 (m2 L1 Lc2 + mp L1 L2) = 8 → c > 0.5·8·1 = 4 (eq. 40).
        assert!((model.x_coeff(1, 1) - 8.0).abs() < 1e-12);
        assert!((model.m_coeff(2) - 2.0 * (0.6667 + 2.0)).abs() < 1e-12);
    }

    /// Builds a random n-link arm with gravity.
    pub(crate) fn random_arm(rng: &mut ChaCha8Rng, n: usize) -> ArmParams {
        let u = |rng: &mut ChaCha8Rng, a: f64, b: f64| -> Vec<f64> {
            (0..n).map(|_| rng.gen_range(a..b)).collect()
        };
        let link_length_m = u(rng, 0.3, 1.5);
        let link_com_m = link_length_m
            .iter()
            .map(|l| l * rng.gen_range(0.1..0.9))
            .collect();
        ArmParams {
            n_links: n,
            link_mass_kg: u(rng, 0.5, 3.0),
            link_length_m,
            link_com_m,
            link_inertia_kgm2: u(rng, 0.01, 0.5),
            payload_mass_kg: rng.gen_range(0.0..1.0),
            gravity_m_s2: 9.81,
            joint_stiffness_nm_rad: u(rng, 500.0, 5000.0),
            motor_inertia_kgm2: u(rng, 0.01, 0.2),
            gear_ratio: u(rng, 1.0, 5.0),
        }
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite_and_matches_mbar_decomposition() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in 1..=7 {
            let p = random_arm(&mut rng, n);
            let model = ArmModel::new(&p);
            let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-3.0..3.0)).collect();
            let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
            let mut mb = [[0.0; MAX_LINKS]; MAX_LINKS];
            model.mass_matrix(&q, &mut m);
            model.mbar(&q, &mut mb);
            // Explicit B M̄ A with B = Aᵀ, A lower-triangular ones (eq. 5).
            for j in 0..n {
                for k in 0..n {
                    let mut v = 0.0;
                    for a in j..n {
                        for b in k..n {
                            v += mb[a][b];
                        }
                    }
                    assert!((m[j][k] - v).abs() < 1e-12 * (1.0 + v.abs()));
                    assert!((m[j][k] - m[k][j]).abs() < 1e-12 * (1.0 + v.abs()));
                }
            }
            // Positive definite: Cholesky pivots positive.
            let mut f = m;
            let mut r = [1.0; MAX_LINKS];
            cholesky_solve(n, &mut f, &mut r);
            for i in 0..n {
                assert!(f[i][i] > 0.0);
            }
        }
    }

    #[test]
    fn coriolis_matches_lagrangian_from_finite_differences() {
        // b = Ṁ q̇ − ½ ∂(q̇ᵀ M q̇)/∂q, both by central differences of M.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for n in 2..=5 {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let dq: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let eps = 1e-6;
            let mut b_ref = vec![0.0; n];
            let mut mp = [[0.0; MAX_LINKS]; MAX_LINKS];
            let mut mm = [[0.0; MAX_LINKS]; MAX_LINKS];
            // Ṁ q̇
            let qp: Vec<f64> = q.iter().zip(&dq).map(|(a, b)| a + eps * b).collect();
            let qm: Vec<f64> = q.iter().zip(&dq).map(|(a, b)| a - eps * b).collect();
            model.mass_matrix(&qp, &mut mp);
            model.mass_matrix(&qm, &mut mm);
            for i in 0..n {
                for j in 0..n {
                    b_ref[i] += (mp[i][j] - mm[i][j]) / (2.0 * eps) * dq[j];
                }
            }
            for (k, bk) in b_ref.iter_mut().enumerate() {
                let mut qp = q.clone();
                let mut qm = q.clone();
                qp[k] += eps;
                qm[k] -= eps;
                model.mass_matrix(&qp, &mut mp);
                model.mass_matrix(&qm, &mut mm);
                let mut d = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        d += dq[i] * (mp[i][j] - mm[i][j]) / (2.0 * eps) * dq[j];
                    }
                }
                *bk -= 0.5 * d;
            }
            let mut b = [0.0; MAX_LINKS];
            model.coriolis(&q, &dq, &mut b);
            for i in 0..n {
                assert!(
                    (b[i] - b_ref[i]).abs() < 1e-6 * (1.0 + b_ref[i].abs()),
                    "n={n} i={i}"
                );
            }
        }
    }

    #[test]
    fn gravity_is_gradient_of_potential_energy() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for n in 1..=6 {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let mut x = [0.0; MAX_STATES];
            for v in x.iter_mut().take(n) {
                *v = rng.gen_range(-2.0..2.0);
            }
            x.copy_within(..n, n);
            let mut h = [0.0; MAX_LINKS];
            model.gravity(&x[..n], &mut h);
            for k in 0..n {
                let eps = 1e-6;
                let mut xp = x;
                let mut xm = x;
                // Move link and motor together so the spring energy stays zero.
                xp[k] += eps;
                xp[n + k] += eps;
                xm[k] -= eps;
                xm[n + k] -= eps;
                let d = (model.energy(&xp[..4 * n]) - model.energy(&xm[..4 * n])) / (2.0 * eps);
                assert!((d - h[k]).abs() < 1e-6 * (1.0 + h[k].abs()));
            }
        }
    }

    #[test]
    fn rk4_conserves_energy_of_unforced_undisturbed_arm() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        for n in [1usize, 2, 4] {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let mut x = [0.0; MAX_STATES];
            for v in x.iter_mut().take(2 * n) {
                *v = rng.gen_range(-0.5..0.5);
            }
            for v in x.iter_mut().skip(2 * n).take(2 * n) {
                *v = rng.gen_range(-1.0..1.0);
            }
            let e0 = model.energy(&x[..4 * n]);
            let mut rk = Rk4::new(n, 1e-3, 8);
            let u = [0.0; MAX_LINKS];
            for k in 0..2000 {
                rk.step(&model, &mut x, k as f64 * 1e-3, &u[..n], |_, f| f.fill(0.0));
            }
            let e1 = model.energy(&x[..4 * n]);
            assert!(
                ((e1 - e0) / e0).abs() < 1e-5,
                "n={n}: energy drifted from {e0} to {e1}"
            );
        }
    }

    #[test]
    fn dynamics_gives_bit_for_bit_the_separate_calls() {
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        for n in 1..=MAX_LINKS {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-3.0..3.0)).collect();
            let dq: Vec<f64> = (0..n).map(|_| rng.gen_range(-3.0..3.0)).collect();
            let (mut m1, mut b1, mut h1) = ([[0.0; MAX_LINKS]; MAX_LINKS], [0.0; 16], [0.0; 16]);
            model.mass_matrix(&q, &mut m1);
            model.coriolis(&q, &dq, &mut b1);
            model.gravity(&q, &mut h1);
            // A scratch matrix left dirty by an earlier call must not matter.
            let mut m2 = [[f64::NAN; MAX_LINKS]; MAX_LINKS];
            let (mut b2, mut h2) = ([0.0; 16], [0.0; 16]);
            model.dynamics(&q, &dq, &mut m2, &mut b2, &mut h2);
            for i in 0..n {
                assert_eq!(m1[i][..n], m2[i][..n], "n={n} row {i}");
            }
            assert_eq!(b1[..n], b2[..n], "n={n}");
            assert_eq!(h1[..n], h2[..n], "n={n}");
        }
    }

    #[test]
    fn rk4_evaluates_a_time_only_disturbance_once_per_stage_time_with_the_same_result() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        for n in [1usize, 2, 5] {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let mut x = [0.0; MAX_STATES];
            for v in x.iter_mut().take(4 * n) {
                *v = rng.gen_range(-0.5..0.5);
            }
            let u: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let dist = |t: f64, f: &mut [f64; 2 * MAX_LINKS]| {
                for (i, v) in f.iter_mut().enumerate().take(2 * n) {
                    *v = (3.0 * t + i as f64).sin();
                }
            };
            let substeps = 4;
            let (mut a, mut b) = (Rk4::new(n, 1e-3, substeps), Rk4::new(n, 1e-3, substeps));
            let (mut xa, mut xb) = (x, x);
            let (mut calls, mut stages, mut distinct) = (0, 0, 0);
            for k in 0..50 {
                let mut times = Vec::new();
                let t = f64::from(k) * 1e-3;
                a.step(&model, &mut xa, t, &u, |ts, f| {
                    calls += 1;
                    dist(ts, f);
                });
                // Reference: the forcing evaluated at every one of the four stages.
                b.step_with(&model, &mut xb, t, |ts, _, ua, f| {
                    times.push(ts);
                    ua[..n].copy_from_slice(&u);
                    dist(ts, f);
                });
                stages += times.len();
                times.dedup_by(|p, q| p.to_bits() == q.to_bits());
                distinct += times.len();
            }
            assert_eq!(xa[..4 * n], xb[..4 * n], "n={n}");
            assert_eq!(stages, 50 * 4 * substeps as usize);
            assert_eq!(calls, distinct, "n={n}: one call per distinct stage time");
            // Per period: each substep's start and middle, and the period's end.
            assert_eq!(
                calls,
                50 * (2 * substeps as usize + 1),
                "n={n}: {calls} calls for {stages} stages"
            );
        }
    }

    #[test]
    fn equilibrium_has_zero_derivative() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        for n in 1..=6 {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let q0: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut x0 = [0.0; MAX_STATES];
            let mut u0 = [0.0; MAX_LINKS];
            model.equilibrium(&q0, &mut x0, &mut u0);
            let mut dx = [1.0; MAX_STATES];
            model.derivative(&x0[..4 * n], &u0[..n], &[0.0; 2 * MAX_LINKS], &mut dx);
            for v in &dx[..4 * n] {
                assert!(v.abs() < 1e-9, "{v}");
            }
        }
    }

    /// `a z` for the n x n corner of `a`.
    fn product(n: usize, a: &SmallMat, z: &[f64]) -> [f64; MAX_LINKS] {
        let mut out = [0.0; MAX_LINKS];
        for (i, v) in out.iter_mut().enumerate().take(n) {
            *v = (0..n).map(|j| a[i][j] * z[j]).sum();
        }
        out
    }

    #[test]
    fn lu_solve_matches_direct_product() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for n in 1..=16 {
            let mut a = [[0.0; MAX_LINKS]; MAX_LINKS];
            let mut z = [0.0; MAX_LINKS];
            for i in 0..n {
                z[i] = rng.gen_range(-1.0..1.0);
                for j in 0..n {
                    a[i][j] = rng.gen_range(-1.0..1.0);
                }
            }
            let mut rhs = product(n, &a, &z);
            let mut af = a;
            lu_solve(n, &mut af, &mut rhs);
            for i in 0..n {
                assert!((rhs[i] - z[i]).abs() < 1e-8, "n={n}");
            }
        }
    }

    #[test]
    fn cholesky_solve_matches_direct_product_for_spd_and_mass_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for n in 1..=16 {
            // B Bᵀ + n I: symmetric positive definite, moderately conditioned.
            let mut b = [[0.0; MAX_LINKS]; MAX_LINKS];
            for row in b.iter_mut().take(n) {
                for v in row.iter_mut().take(n) {
                    *v = rng.gen_range(-1.0..1.0);
                }
            }
            let mut a = [[0.0; MAX_LINKS]; MAX_LINKS];
            for i in 0..n {
                for j in 0..n {
                    a[i][j] = (0..n).map(|k| b[i][k] * b[j][k]).sum::<f64>()
                        + if i == j { n as f64 } else { 0.0 };
                }
            }
            let z: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut rhs = product(n, &a, &z);
            let mut af = a;
            cholesky_solve(n, &mut af, &mut rhs);
            for i in 0..n {
                assert!(
                    (rhs[i] - z[i]).abs() < 1e-12,
                    "n={n}: {} vs {}",
                    rhs[i],
                    z[i]
                );
            }
        }
        // The arm's own mass matrices, against LU with pivoting.
        for n in 1..=7 {
            let model = ArmModel::new(&random_arm(&mut rng, n));
            let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-3.0..3.0)).collect();
            let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
            model.mass_matrix(&q, &mut m);
            let mut r = [0.0; MAX_LINKS];
            for v in r.iter_mut().take(n) {
                *v = rng.gen_range(-10.0..10.0);
            }
            let (mut m_c, mut m_lu, mut r_c, mut r_lu) = (m, m, r, r);
            cholesky_solve(n, &mut m_c, &mut r_c);
            lu_solve(n, &mut m_lu, &mut r_lu);
            for i in 0..n {
                let tol = 1e-10 * (1.0 + r_lu[i].abs());
                assert!(
                    (r_c[i] - r_lu[i]).abs() < tol,
                    "n={n}: {} vs {}",
                    r_c[i],
                    r_lu[i]
                );
            }
        }
    }
}
