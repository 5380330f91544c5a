#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
#![allow(clippy::needless_range_loop)]
//! Property tests over random arms: designs converge, closed loops are stable, the discrete
//! observer tracks the continuous one.

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::linalg;
use arm_control::model::ArmModel;
use arm_control::observer::StateObserver;
use arm_control::MAX_STATES;
use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;
use proptest::prelude::*;
use shared_types::MAX_LINKS;

/// A scenario for an n-link arm with the given per-link parameters and weights like eq. (47).
fn scenario(
    n: usize,
    mass: &[f64],
    length: &[f64],
    k: &[f64],
    jm: &[f64],
    gravity: f64,
) -> Scenario {
    let mut s = Scenario::paper_two_link();
    s.name = format!("random_{n}");
    let a = &mut s.arm;
    a.n_links = n;
    a.link_mass_kg = mass[..n].to_vec();
    a.link_length_m = length[..n].to_vec();
    a.link_com_m = length[..n].iter().map(|l| 0.5 * l).collect();
    a.link_inertia_kgm2 = (0..n)
        .map(|i| mass[i] * length[i] * length[i] / 12.0)
        .collect();
    a.gravity_m_s2 = gravity;
    a.joint_stiffness_nm_rad = k[..n].to_vec();
    a.motor_inertia_kgm2 = jm[..n].to_vec();
    a.gear_ratio = vec![3.0; n];
    s.x0 = vec![0.0; 4 * n];
    s.x_hat0 = vec![0.0; 4 * n];
    s.lqr.q_diag = vec![20.0; 4 * n];
    s.lqr.r_diag = vec![1.0; n];
    s.observer.w_diag = [vec![0.0; 2 * n], vec![50.0; 2 * n]].concat();
    s.observer.v_diag = vec![1e-8; 2 * n];
    s.disturbance = Default::default();
    s.ndo.allow_gain_below_bound = true;
    s.validate().unwrap();
    s
}

fn riccati_residual(a: &Mat<f64>, b: &Mat<f64>, q: &Mat<f64>, r: &Mat<f64>, x: &Mat<f64>) -> f64 {
    let rinv = r.partial_piv_lu().inverse();
    let res = a.transpose() * x + x * a - x * b * &rinv * b.transpose() * x + q;
    res.norm_max() / (1.0 + x.norm_max())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn lqr_and_observer_designs_are_stable_for_random_arms(
        n in 2usize..=6,
        mass in prop::collection::vec(0.3f64..4.0, 6),
        length in prop::collection::vec(0.3f64..2.5, 6),
        k in prop::collection::vec(300.0f64..8000.0, 6),
        jm in prop::collection::vec(0.02f64..0.3, 6),
        gravity in prop_oneof![Just(0.0), Just(9.81)],
    ) {
        let s = scenario(n, &mass, &length, &k, &jm, gravity);
        let d = Design::new(&s).unwrap();
        // Closed loop A − B_τ K Hurwitz, observer A − Gᵀ C Hurwitz.
        let gear = d.model.gear_ratio().to_vec();
        let b_tau = Mat::<f64>::from_fn(4 * n, n, |r, c| d.B_u[(r, c)] * gear[c]);
        let acl = &d.A - &b_tau * &d.lqr_gain;
        prop_assert!(linalg::spectral_abscissa(acl.as_ref()) < 0.0);
        let c = Mat::<f64>::from_fn(2 * n, 4 * n, |r, c| if r == c { 1.0 } else { 0.0 });
        let aobs = &d.A - &d.observer_gain * &c;
        prop_assert!(linalg::spectral_abscissa(aobs.as_ref()) < 0.0);
        // Riccati residual of the LQR solution, recomputed independently here.
        let q = Mat::<f64>::from_fn(4 * n, 4 * n, |i, j| if i == j { s.lqr.q_diag[i] } else { 0.0 });
        let r = Mat::<f64>::from_fn(n, n, |i, j| if i == j { s.lqr.r_diag[i] } else { 0.0 });
        let sol = linalg::care(d.A.as_ref(), b_tau.as_ref(), q.as_ref(), r.as_ref()).unwrap();
        prop_assert!(riccati_residual(&d.A, &b_tau, &q, &r, &sol.X) < 1e-8);
        prop_assert!((&sol.K - &d.lqr_gain).norm_max() < 1e-9 * (1.0 + d.lqr_gain.norm_max()));
        // Discrete observer matrix: Φ is Schur stable.
        let ns = 4 * n;
        let phi = Mat::<f64>::from_fn(ns, ns, |r, c| d.observer.w[r * d.observer.cols + c]);
        prop_assert!(linalg::spectral_radius(phi.as_ref()) < 1.0);
    }

    #[test]
    fn tight_bound_never_exceeds_paper_bound(
        n in 2usize..=5,
        mass in prop::collection::vec(0.3f64..4.0, 6),
        length in prop::collection::vec(0.3f64..2.5, 6),
        speed in 0.1f64..5.0,
    ) {
        let s = scenario(n, &mass, &length, &[1000.0; 6], &[0.1; 6], 0.0);
        let m = ArmModel::new(&s.arm);
        let sp = vec![speed; n];
        let tight = arm_control::bound::tight_bound(&m, &sp);
        let paper = arm_control::bound::paper_bound(&m, &sp);
        prop_assert!(tight > 0.0);
        prop_assert!(tight <= paper * (1.0 + 1e-9), "tight {} > paper {}", tight, paper);
    }
}

/// The discrete observer, fed samples, tracks the continuous observer integrated finely
/// alongside the true plant (same held torque).
#[test]
fn discrete_observer_tracks_continuous_observer() {
    let mut s = Scenario::paper_two_link();
    s.x_hat0 = vec![1.4, 1.6, 1.5, 1.5, 0.0, 0.0, 0.0, 0.0];
    let d = Design::new(&s).unwrap();
    let n = 2;
    let ns = 8;
    let model = ArmModel::new(&s.arm);
    let profile = s.profile();
    let mut obs = StateObserver::new(&d, &s.x_hat0);
    let mut x = [0.0; MAX_STATES];
    x[..ns].copy_from_slice(&s.x0);
    let mut xc = [0.0; MAX_STATES];
    xc[..ns].copy_from_slice(&s.x_hat0);
    obs.start(&x[..2 * n]);
    let l = &d.observer_gain;
    let a = &d.A;
    // d/dt [x; x̂c] with u held; fine RK4 (100 substeps per 1 ms period).
    let deriv = |t: f64, z: &[f64; 2 * MAX_STATES], u: &[f64], out: &mut [f64; 2 * MAX_STATES]| {
        let mut f = [0.0; 32];
        profile.eval_into(t, &mut f);
        let mut dx = [0.0; MAX_STATES];
        model.derivative(&z[..ns], u, &f, &mut dx);
        out[..ns].copy_from_slice(&dx[..ns]);
        for r in 0..ns {
            let mut v = 0.0;
            for c in 0..ns {
                v += a[(r, c)] * z[ns + c];
            }
            if r >= 3 * n {
                v += d.B_u[(r, r - 3 * n)] * u[r - 3 * n];
            }
            for c in 0..2 * n {
                v += l[(r, c)] * (z[c] - z[ns + c]);
            }
            out[ns + r] = v;
        }
    };
    let dt = d.dt;
    let sub = 100;
    let h = dt / sub as f64;
    let mut u = [0.0; 16];
    let mut worst: f64 = 0.0;
    let mut peak: f64 = 0.0;
    for k in 0..3000 {
        // Controller on the discrete estimate (same u for both observers).
        let mut xh = [0.0; MAX_STATES];
        obs.estimate(&mut xh);
        if k > 0 {
            for i in 2 * n..ns {
                worst = worst.max((xh[i] - xc[i]).abs());
                peak = peak.max(xc[i].abs());
            }
        }
        for r in 0..n {
            let mut tau = 0.0;
            for c in 0..ns {
                let xt = if c < 2 * n { x[c] } else { xh[c] };
                tau -= d.lqr_gain[(r, c)] * xt;
            }
            u[r] = 3.0 * tau;
        }
        let mut z = [0.0; 2 * MAX_STATES];
        z[..ns].copy_from_slice(&x[..ns]);
        z[ns..2 * ns].copy_from_slice(&xc[..ns]);
        for j in 0..sub {
            let t = k as f64 * dt + j as f64 * h;
            let (mut k1, mut k2, mut k3, mut k4) = ([0.0; 128], [0.0; 128], [0.0; 128], [0.0; 128]);
            deriv(t, &z, &u[..n], &mut k1);
            let mut tmp = z;
            for i in 0..2 * ns {
                tmp[i] = z[i] + 0.5 * h * k1[i];
            }
            deriv(t + 0.5 * h, &tmp, &u[..n], &mut k2);
            for i in 0..2 * ns {
                tmp[i] = z[i] + 0.5 * h * k2[i];
            }
            deriv(t + 0.5 * h, &tmp, &u[..n], &mut k3);
            for i in 0..2 * ns {
                tmp[i] = z[i] + h * k3[i];
            }
            deriv(t + h, &tmp, &u[..n], &mut k4);
            for i in 0..2 * ns {
                z[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        x[..ns].copy_from_slice(&z[..ns]);
        xc[..ns].copy_from_slice(&z[ns..2 * ns]);
        obs.step(&x[..2 * n], &u[..n], &[0.0; 2 * MAX_LINKS]);
    }
    println!("max |discrete - continuous| speed estimate: {worst:.3e} (peak speed {peak:.3})");
    assert!(peak > 0.1, "the test must move the arm");
    assert!(
        worst < 0.01 * peak,
        "discrete observer drifts: {worst} vs peak {peak}"
    );
}
