//! The whole discrete control cycle linearised about the operating point, as one LTI system
//! `z_{k+1} = A z_k + B w_k` in the loop period.
//!
//! Linearisation with zero disturbance about x_op, u_op (where ψ = 0, f̂ = 0): b(q, q̇) is
//! quadratic in q̇ and drops out, M(q) multiplies terms that vanish at the operating point and
//! is frozen at M(q_op), h is replaced by its Jacobian H = ∂h/∂q at q_op. Per cycle, exactly in
//! the order of [`crate::sim::simulate`] (deviations from the operating point, δ dropped below):
//!
//! ```text
//! y_k  = C x_k + v_k                                             measurement (+ noise)
//! x̂_k  = Φo x̂_{k−1} + Γu u_{k−1} + Γ0 y_{k−1} + Γ1 y_k [+ Γf f̂_{k−1}]   state observer
//! p_k  = c [A_low q̇̂_L; q̇̂_a]                                      eq. (20)
//! ψ_L  = S ψ_L + (I − S) r_p,  r_p = K(q_L − q_a) + H q_L − p_L   NDO link block, S = M(M + dt c A_low)⁻¹
//! ψ_m  = (ψ_m + g r_m)/(1 + g), r_m = K(q_a − q_L) − u_{k−1} − p_m,  g = dt c / J
//! f̂_k  = ψ_k + p_k                                               eq. (18)
//! u_k  = −N K_lqr [y_k; q̇̂_k] − (f̂_L + f̂_m if compensation)          eq. (19), (50)
//! x_{k+1} = Φ x_k + Γ u_in + Γ_f f_k                              ZOH of the actual arm
//! ```
//!
//! with `u_in = u_k`, or `u_{k−1}` with the one-period transport delay (so the delay needs no
//! state of its own: u_{k−1} is in the loop state already). f̂_{k−1} = ψ_{k−1} + P x̂_{k−1} is a
//! function of the state, so it needs none either. The plant is the scenario's *actual* arm
//! (`Scenario::actual_arm`), friction linearised at zero speed (viscous b plus the Coulomb
//! slope F_c / v_s of `F_c tanh(v / v_s)` as damping on q̇_L and q̇_a), and the first-order
//! actuator lag as one more continuous state per joint (ZOH of the augmented system).
//! Saturation is ignored (a linear model cannot have it: the loop is analysed for torques
//! inside the limits).
//!
//! Loop state `z_k = [x_k; x̂_{k−1}; y_{k−1}; ψ_{k−1}; u_{k−1}; u_lag(t_k)]` (see
//! [`LoopLayout`]), inputs `w_k = [f_k (2n, held over the period); v_k (2n)]`, outputs f̂_k
//! (2n) and q_L(t_k) (n). Zero state = the nonlinear loop started at rest at x_op with
//! x̂(0) = x_op, so [`LoopModel::simulate`] is directly comparable with a small-signal run of
//! [`crate::sim::simulate`] (`crates/arm-control/tests/tuning.rs` does that).

use faer::linalg::solvers::Solve;
use faer::Mat;

use super::per_link;
use crate::config::Scenario;
use crate::design::{disturbance_input, linearize, Design};
use crate::linalg;
use crate::model::ArmModel;
use crate::MAX_STATES;
use shared_types::MAX_LINKS;

/// Offsets of the blocks of the loop state z.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopLayout {
    /// Number of links n.
    pub n: usize,
    /// x_k, the plant state (4n), at 0.
    pub plant: usize,
    /// x̂_{k−1} (4n).
    pub x_hat: usize,
    /// y_{k−1} (2n).
    pub y_prev: usize,
    /// ψ_{k−1} (2n).
    pub psi: usize,
    /// u_{k−1} (n), the command.
    pub u_prev: usize,
    /// Actuator lag state at t_k (n), when `lag_s > 0`.
    pub lag: Option<usize>,
    /// Dimension of z.
    pub dim: usize,
}

impl LoopLayout {
    fn new(n: usize, lag: bool) -> Self {
        let ns = 4 * n;
        let u_prev = 2 * ns + 4 * n;
        let lag = lag.then_some(u_prev + n);
        Self {
            n,
            plant: 0,
            x_hat: ns,
            y_prev: 2 * ns,
            psi: 2 * ns + 2 * n,
            u_prev,
            lag,
            dim: u_prev + n + if lag.is_some() { n } else { 0 },
        }
    }
}

/// A quantity that is linear in the loop state and the inputs: `q = Z z_k + W w_k`.
#[derive(Debug, Clone)]
struct Lin {
    z: Mat<f64>,
    w: Mat<f64>,
}

impl Lin {
    /// Rows `start..start + len` of z itself.
    fn state(nz: usize, nw: usize, start: usize, len: usize) -> Self {
        Self {
            z: Mat::from_fn(len, nz, |r, c| f64::from(u8::from(c == start + r))),
            w: Mat::zeros(len, nw),
        }
    }

    /// Rows `start..start + len` of the input w.
    fn input(nz: usize, nw: usize, start: usize, len: usize) -> Self {
        Self {
            z: Mat::zeros(len, nz),
            w: Mat::from_fn(len, nw, |r, c| f64::from(u8::from(c == start + r))),
        }
    }

    /// `m · self`.
    fn map(&self, m: &Mat<f64>) -> Self {
        Self {
            z: m * &self.z,
            w: m * &self.w,
        }
    }

    fn plus(&self, o: &Self) -> Self {
        Self {
            z: &self.z + &o.z,
            w: &self.w + &o.w,
        }
    }

    fn minus(&self, o: &Self) -> Self {
        Self {
            z: &self.z - &o.z,
            w: &self.w - &o.w,
        }
    }

    fn rows(&self, start: usize, len: usize) -> Self {
        Self {
            z: self.z.as_ref().subrows(start, len).to_owned(),
            w: self.w.as_ref().subrows(start, len).to_owned(),
        }
    }

    /// The parts one below the other.
    fn stack(parts: &[&Self]) -> Self {
        let rows: usize = parts.iter().map(|p| p.z.nrows()).sum();
        let (nz, nw) = (parts[0].z.ncols(), parts[0].w.ncols());
        let mut z = Mat::zeros(rows, nz);
        let mut w = Mat::zeros(rows, nw);
        let mut at = 0;
        for p in parts {
            let r = p.z.nrows();
            z.as_mut().subrows_mut(at, r).copy_from(&p.z);
            w.as_mut().subrows_mut(at, r).copy_from(&p.w);
            at += r;
        }
        Self { z, w }
    }
}

fn diag(v: &[f64]) -> Mat<f64> {
    Mat::from_fn(v.len(), v.len(), |i, j| if i == j { v[i] } else { 0.0 })
}

/// Friction damping at zero speed per channel (links then motors) [N m s/rad]:
/// d/dv (b v + F_c tanh(v / v_s)) at v = 0 = b + F_c / v_s.
pub fn friction_damping(s: &Scenario) -> Vec<f64> {
    let n = s.n();
    let f = &s.plant.friction;
    let vs = f.coulomb_smoothing_rad_s;
    let slope = |visc: &[f64], coul: &[f64]| {
        let (b, fc) = (per_link(visc, n), per_link(coul, n));
        (0..n)
            .map(|i| b[i] + if vs > 0.0 { fc[i] / vs } else { 0.0 })
            .collect::<Vec<_>>()
    };
    let mut d = slope(&f.link_viscous_nms_rad, &f.link_coulomb_nm);
    d.extend(slope(&f.motor_viscous_nms_rad, &f.motor_coulomb_nm));
    d
}

/// Continuous linearisation of the actual arm with friction about x_op: (A, B_u, E), states
/// [x; u_lag] when the actuator has a lag (then the input is the lag's input).
fn plant_continuous(s: &Scenario, x_op: &[f64]) -> (Mat<f64>, Mat<f64>, Mat<f64>) {
    let n = s.n();
    let ns = 4 * n;
    let actual = ArmModel::new(&s.actual_arm());
    // linearize() reads only q_L of x_op (M, ∂h/∂q); the actual arm may differ from the
    // nominal one, but is linearised at the same posture.
    let (mut a, b) = linearize(&actual, x_op);
    let e = disturbance_input(&actual, x_op);
    let damp = friction_damping(s);
    for r in 0..n {
        for c in 0..n {
            // M⁻¹ is the link block of E: q̈_L gets −M⁻¹ D_L q̇_L.
            a[(2 * n + r, 2 * n + c)] -= e[(2 * n + r, c)] * damp[c];
        }
        a[(3 * n + r, 3 * n + r)] -= e[(3 * n + r, n + r)] * damp[n + r];
    }
    let lag = s.plant.actuator.lag_s;
    if lag <= 0.0 {
        return (a, b, e);
    }
    let np = ns + n;
    let mut aa = Mat::<f64>::zeros(np, np);
    aa.as_mut().submatrix_mut(0, 0, ns, ns).copy_from(&a);
    aa.as_mut().submatrix_mut(0, ns, ns, n).copy_from(&b);
    let mut bb = Mat::<f64>::zeros(np, n);
    let mut ee = Mat::<f64>::zeros(np, 2 * n);
    ee.as_mut().submatrix_mut(0, 0, ns, 2 * n).copy_from(&e);
    for i in 0..n {
        aa[(ns + i, ns + i)] = -1.0 / lag;
        bb[(ns + i, i)] = 1.0 / lag;
    }
    (aa, bb, ee)
}

/// The c-independent parts of the loop model of one scenario and design; [`LoopBuilder::at`]
/// assembles the loop for any NDO gain c (the observer does not depend on c, so a scan over c
/// needs no new design).
#[derive(Debug, Clone)]
pub struct LoopBuilder {
    layout: LoopLayout,
    dt: f64,
    compensation: bool,
    delay: bool,
    /// ZOH of the plant (with the lag state if any): Φ, Γ_u, Γ_f.
    phi: Mat<f64>,
    gam_u: Mat<f64>,
    gam_f: Mat<f64>,
    /// Observer blocks Φo, Γu, Γ0, Γ1 and Γf (when the observer uses f̂).
    obs: [Mat<f64>; 4],
    obs_f: Option<Mat<f64>>,
    /// Nominal M(q_op), ∂h/∂q(q_op), stiffness, joint-side motor inertia.
    m_op: Mat<f64>,
    h_jac: Mat<f64>,
    k: Vec<f64>,
    j: Vec<f64>,
    /// −N K_lqr (n x 4n): δu from δx̃.
    lqr: Mat<f64>,
}

impl LoopBuilder {
    /// The loop of scenario `s` with design `d`, compensation as configured
    /// (`s.ndo.compensation`).
    pub fn new(s: &Scenario, d: &Design) -> Self {
        Self::with_compensation(s, d, s.ndo.compensation)
    }

    /// The loop with NDO compensation (eq. 19) on or off, at the operating point.
    pub fn with_compensation(s: &Scenario, d: &Design, compensation: bool) -> Self {
        Self::frozen(s, d, compensation, &d.x_op[..d.n])
    }

    /// The loop linearised at the posture `q_l` (n link angles) instead of the operating
    /// point: plant and NDO (M, ∂h/∂q) at `q_l`, the LQR and the state observer as designed (at
    /// the operating point). A "frozen posture" model: the arm passes through other postures
    /// on its way to the set point, and the NDO's and plant's dynamics change with M(q).
    pub fn frozen(s: &Scenario, d: &Design, compensation: bool, q_l: &[f64]) -> Self {
        let n = d.n;
        let ns = 4 * n;
        let act = &s.plant.actuator;
        let layout = LoopLayout::new(n, act.lag_s > 0.0);
        let mut x_lin = [0.0; MAX_STATES];
        x_lin[..n].copy_from_slice(&q_l[..n]);
        let (a, b, e) = plant_continuous(s, &x_lin[..ns]);
        let np = a.nrows();
        let mut be = Mat::<f64>::zeros(np, 3 * n);
        be.as_mut().subcols_mut(0, n).copy_from(&b);
        be.as_mut().subcols_mut(n, 2 * n).copy_from(&e);
        let (phi, gam) = linalg::zoh(a.as_ref(), be.as_ref(), d.dt);
        let o = &d.observer;
        let block = |c0: usize, w: usize| Mat::from_fn(ns, w, |r, c| o.w[r * o.cols + c0 + c]);
        let obs = [
            block(0, ns),
            block(ns, n),
            block(ns + n, 2 * n),
            block(ns + 3 * n, 2 * n),
        ];
        let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
        d.model.mass_matrix(&q_l[..n], &mut m);
        // The estimator feeds f̂_1 to the observer as M(q_op) M(q)⁻¹ f̂_1 (see
        // `Estimator::at_op_point`): at a frozen posture q that is a constant factor on Γ_f's
        // link columns.
        let obs_f = (o.f_cols > 0).then(|| {
            let mut m_design = [[0.0; MAX_LINKS]; MAX_LINKS];
            d.model.mass_matrix(&d.x_op[..n], &mut m_design);
            let mq = Mat::<f64>::from_fn(n, n, |r, c| m[r][c]);
            let md = Mat::<f64>::from_fn(n, n, |r, c| m_design[r][c]);
            let t = &md * mq.partial_piv_lu().solve(Mat::<f64>::identity(n, n));
            let mut g = block(ns + 5 * n, o.f_cols);
            let links = g.as_ref().subcols(0, n) * &t;
            g.as_mut().subcols_mut(0, n).copy_from(&links);
            g
        });
        let mut dh = [[0.0; MAX_LINKS]; MAX_LINKS];
        d.model.gravity_jacobian(&q_l[..n], &mut dh);
        let gear = d.model.gear_ratio();
        Self {
            layout,
            dt: d.dt,
            compensation,
            delay: act.delay_periods > 0,
            gam_u: gam.as_ref().subcols(0, n).to_owned(),
            gam_f: gam.as_ref().subcols(n, 2 * n).to_owned(),
            phi,
            obs,
            obs_f,
            m_op: Mat::from_fn(n, n, |r, c| m[r][c]),
            h_jac: Mat::from_fn(n, n, |r, c| dh[r][c]),
            k: d.model.stiffness().to_vec(),
            j: d.model.motor_inertia().to_vec(),
            lqr: Mat::from_fn(n, ns, |r, c| -gear[r] * d.lqr_gain[(r, c)]),
        }
    }

    /// Loop period [s].
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Number of links.
    pub fn n(&self) -> usize {
        self.layout.n
    }

    /// p(q̇) of eq. (20) as a matrix on the observer state x̂ (2n x 4n).
    fn p_matrix(&self, c: f64) -> Mat<f64> {
        let n = self.layout.n;
        Mat::from_fn(2 * n, 4 * n, |r, col| {
            let hit = if r < n {
                col >= 2 * n && col - 2 * n <= r
            } else {
                col == 3 * n + (r - n)
            };
            if hit {
                c
            } else {
                0.0
            }
        })
    }

    /// S = M (M + dt c A_low)⁻¹, the link block's backward-Euler factor (see [`crate::ndo`]).
    pub fn link_factor(&self, c: f64) -> Mat<f64> {
        let n = self.layout.n;
        let hc = self.dt * c;
        let lhs = Mat::from_fn(n, n, |r, col| {
            self.m_op[(r, col)] + if col <= r { hc } else { 0.0 }
        });
        // S = M X with X = lhs⁻¹; solve lhsᵀ Sᵀ = Mᵀ instead of forming the inverse.
        let st = lhs
            .transpose()
            .partial_piv_lu()
            .solve(self.m_op.transpose());
        st.transpose().to_owned()
    }

    /// Motor-block factors g_i = dt c / J_i.
    pub fn motor_factors(&self, c: f64) -> Vec<f64> {
        self.j.iter().map(|j| self.dt * c / j).collect()
    }

    /// The NDO update: ψ_k and f̂_k from ψ_{k−1}, the measurement, the command u_{k−1} and the
    /// new observer state (see the module docs).
    fn ndo(&self, c: f64, psi_prev: &Lin, y: &Lin, u_prev: &Lin, xh: &Lin) -> (Lin, Lin) {
        let n = self.layout.n;
        let pk = xh.map(&self.p_matrix(c));
        let (ql, qa) = (y.rows(0, n), y.rows(n, n));
        let kd = diag(&self.k);
        let rp = ql
            .minus(&qa)
            .map(&kd)
            .plus(&ql.map(&self.h_jac))
            .minus(&pk.rows(0, n));
        let s = self.link_factor(c);
        let i_s = Mat::<f64>::identity(n, n) - &s;
        let psi_l = psi_prev.rows(0, n).map(&s).plus(&rp.map(&i_s));
        let rm = qa.minus(&ql).map(&kd).minus(u_prev).minus(&pk.rows(n, n));
        let g = self.motor_factors(c);
        let keep: Vec<f64> = g.iter().map(|g| 1.0 / (1.0 + g)).collect();
        let take: Vec<f64> = g.iter().map(|g| g / (1.0 + g)).collect();
        let psi_m = psi_prev
            .rows(n, n)
            .map(&diag(&keep))
            .plus(&rm.map(&diag(&take)));
        let psi = Lin::stack(&[&psi_l, &psi_m]);
        let fh = psi.plus(&pk);
        (psi, fh)
    }

    /// The loop with NDO gain `c`.
    pub fn at(&self, c: f64) -> LoopModel {
        let l = self.layout;
        let n = l.n;
        let ns = 4 * n;
        let (nz, nw) = (l.dim, 4 * n);
        let st = |start, len| Lin::state(nz, nw, start, len);
        let x = st(l.plant, ns);
        let xh_prev = st(l.x_hat, ns);
        let y_prev = st(l.y_prev, 2 * n);
        let psi_prev = st(l.psi, 2 * n);
        let u_prev = st(l.u_prev, n);
        let f = Lin::input(nz, nw, 0, 2 * n);
        let v = Lin::input(nz, nw, 2 * n, 2 * n);
        let y = x.rows(0, 2 * n).plus(&v);
        let p = self.p_matrix(c);
        let [phi_o, gam_u, gam_0, gam_1] = &self.obs;
        let mut xh = xh_prev
            .map(phi_o)
            .plus(&u_prev.map(gam_u))
            .plus(&y_prev.map(gam_0))
            .plus(&y.map(gam_1));
        if let Some(gam_f) = &self.obs_f {
            // f̂_{k−1} = ψ_{k−1} + p(q̇̂_{k−1}), both in the loop state.
            let fh_prev = psi_prev.plus(&xh_prev.map(&p));
            xh = xh.plus(&fh_prev.map(gam_f));
        }
        let (psi, fh) = self.ndo(c, &psi_prev, &y, &u_prev, &xh);
        let x_tilde = Lin::stack(&[&y, &xh.rows(2 * n, 2 * n)]);
        let mut u = x_tilde.map(&self.lqr);
        if self.compensation {
            u = u.minus(&fh.rows(0, n)).minus(&fh.rows(n, n));
        }
        let u_in = if self.delay { &u_prev } else { &u };
        let plant = match l.lag {
            Some(at) => Lin::stack(&[&x, &st(at, n)]),
            None => x.clone(),
        };
        let next = plant
            .map(&self.phi)
            .plus(&u_in.map(&self.gam_u))
            .plus(&f.map(&self.gam_f));
        let mut parts = vec![next.rows(0, ns), xh, y, psi, u];
        if l.lag.is_some() {
            parts.push(next.rows(ns, n));
        }
        let z_next = Lin::stack(&parts.iter().collect::<Vec<_>>());
        LoopModel {
            n,
            dt: self.dt,
            c,
            layout: l,
            a: z_next.z,
            b: z_next.w,
            c_fhat: fh.z,
            d_fhat: fh.w,
            c_ql: x.rows(0, n).z,
        }
    }
}

/// The linear loop at one gain: `z_{k+1} = A z_k + B w_k`, `f̂_k = C_f z_k + D_f w_k`,
/// `q_L,k = C_q z_k`, with `w_k = [f_k; v_k]`.
#[derive(Debug, Clone)]
pub struct LoopModel {
    /// Number of links.
    pub n: usize,
    /// Loop period [s].
    pub dt: f64,
    /// NDO gain.
    pub c: f64,
    /// Where the blocks of z sit.
    pub layout: LoopLayout,
    /// State matrix (dim x dim).
    pub a: Mat<f64>,
    /// Input matrix (dim x 4n): columns 0..2n disturbance f, 2n..4n measurement noise v.
    pub b: Mat<f64>,
    /// f̂_k from z_k (2n x dim).
    pub c_fhat: Mat<f64>,
    /// f̂_k from w_k (2n x 4n); its f columns are zero (f_k acts after t_k).
    pub d_fhat: Mat<f64>,
    /// q_L(t_k) − q_L,op from z_k (n x dim).
    pub c_ql: Mat<f64>,
}

/// Outputs of [`LoopModel::simulate`], one row per cycle.
#[derive(Debug, Clone)]
pub struct LinearTrace {
    /// Number of links.
    pub n: usize,
    /// f̂_k (2n per cycle, flat).
    pub f_hat: Vec<f64>,
    /// q_L(t_k) − q_L,op (n per cycle, flat).
    pub q_l: Vec<f64>,
}

impl LinearTrace {
    /// f̂ of cycle k (2n).
    pub fn f_hat(&self, k: usize) -> &[f64] {
        &self.f_hat[2 * self.n * k..2 * self.n * (k + 1)]
    }

    /// q_L deviation of cycle k (n).
    pub fn q_l(&self, k: usize) -> &[f64] {
        &self.q_l[self.n * k..self.n * (k + 1)]
    }
}

/// `out = m · x` for a row-major copy of a matrix.
fn mat_vec(m: &[f64], cols: usize, x: &[f64], out: &mut [f64]) {
    for (r, o) in out.iter_mut().enumerate() {
        *o = m[r * cols..(r + 1) * cols]
            .iter()
            .zip(x)
            .map(|(a, b)| a * b)
            .sum();
    }
}

fn row_major(m: &Mat<f64>) -> Vec<f64> {
    (0..m.nrows())
        .flat_map(|r| (0..m.ncols()).map(move |c| m[(r, c)]))
        .collect()
}

impl LoopModel {
    /// Spectral radius of A (NaN if the eigensolver fails).
    pub fn spectral_radius(&self) -> f64 {
        linalg::spectral_radius(self.a.as_ref())
    }

    /// True when every pole is strictly inside the unit circle.
    pub fn is_stable(&self) -> bool {
        self.spectral_radius() < 1.0
    }

    /// Runs the linear loop from z_0 = 0 for `steps` cycles; `input(k, w)` writes
    /// w_k = [f_k; v_k] (4n).
    pub fn simulate(&self, steps: usize, mut input: impl FnMut(usize, &mut [f64])) -> LinearTrace {
        let (n, nz, nw) = (self.n, self.layout.dim, 4 * self.n);
        let (a, b) = (row_major(&self.a), row_major(&self.b));
        let (cf, df, cq) = (
            row_major(&self.c_fhat),
            row_major(&self.d_fhat),
            row_major(&self.c_ql),
        );
        let mut z = vec![0.0; nz];
        let mut w = vec![0.0; nw];
        let (mut az, mut bw) = (vec![0.0; nz], vec![0.0; nz]);
        let (mut f1, mut f2) = (vec![0.0; 2 * n], vec![0.0; 2 * n]);
        let mut q = vec![0.0; n];
        let mut trace = LinearTrace {
            n,
            f_hat: Vec::with_capacity(steps * 2 * n),
            q_l: Vec::with_capacity(steps * n),
        };
        for k in 0..steps {
            w.fill(0.0);
            input(k, &mut w);
            mat_vec(&cq, nz, &z, &mut q);
            mat_vec(&cf, nz, &z, &mut f1);
            mat_vec(&df, nw, &w, &mut f2);
            trace.q_l.extend_from_slice(&q);
            trace.f_hat.extend(f1.iter().zip(&f2).map(|(a, b)| a + b));
            mat_vec(&a, nz, &z, &mut az);
            mat_vec(&b, nw, &w, &mut bw);
            for ((zi, a), b) in z.iter_mut().zip(&az).zip(&bw) {
                *zi = a + b;
            }
        }
        trace
    }
}
