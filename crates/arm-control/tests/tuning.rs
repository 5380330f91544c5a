#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! The NDO gain design maths (`arm_control::tuning`) against the nonlinear loop
//! (`sim::simulate`), closed forms and Monte-Carlo runs.

use arm_control::config::{Scenario, SensorConfig};
use arm_control::design::{Design, DesignError};
use arm_control::disturbance::DisturbanceTerm;
use arm_control::record::RunRecord;
use arm_control::sim::simulate;
use arm_control::tuning::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Link-1 and motor-2 disturbances of the small-signal runs [N m].
const F_LINK1: f64 = 0.01;
const F_MOTOR2: f64 = -0.02;

/// The paper's arm and gains, started at rest at the set point (x0 = x̂0 = x_op) with small
/// constant disturbances on link 1 and motor 2, so that the nonlinear loop stays within
/// ~1e-4 rad of the operating point.
fn small_signal(obs: bool, c: f64, secs: f64) -> Scenario {
    let mut s = Scenario::paper_two_link();
    s.observer.use_disturbance_estimate = obs;
    s.ndo.c = c;
    s.x0 = vec![0.0; 8];
    s.x_hat0 = vec![0.0; 8];
    s.timing.duration_s = secs;
    s.disturbance.link = vec![vec![DisturbanceTerm::Constant { value: F_LINK1 }], vec![]];
    s.disturbance.motor = vec![vec![], vec![DisturbanceTerm::Constant { value: F_MOTOR2 }]];
    s
}

/// The same at the set point q = (0, 1.5) rad (where M differs from M(0) by 3x in M_11).
fn small_signal_bent(obs: bool, c: f64, secs: f64) -> Scenario {
    let mut s = small_signal(obs, c, secs);
    s.lqr.setpoint_rad = Some(vec![0.0, 1.5]);
    s.x0 = vec![0.0, 1.5, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0];
    s.x_hat0 = s.x0.clone();
    s
}

/// Largest relative deviation of the linear model from the nonlinear run over the whole
/// run: (f̂, q_L), each relative to the run's largest |f̂| and |q_L − q_op|.
fn linear_vs_nonlinear(s: &Scenario) -> (f64, f64) {
    let d = Design::new(s).unwrap();
    let m = LoopBuilder::new(s, &d).at(s.ndo.c);
    let run = simulate(s, true).unwrap();
    let trace = m.simulate(run.records.len(), |_, w| {
        w[0] = F_LINK1;
        w[3] = F_MOTOR2;
    });
    let (mut f_max, mut f_err, mut q_max, mut q_err) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (k, r) in run.records.iter().enumerate() {
        let fh = [r.fhat_l[0], r.fhat_l[1], r.fhat_a[0], r.fhat_a[1]];
        for (i, f) in fh.iter().enumerate() {
            f_max = f_max.max(f.abs());
            f_err = f_err.max((f - trace.f_hat(k)[i]).abs());
        }
        for i in 0..2 {
            let dq = r.q_l[i] - d.x_op[i];
            q_max = q_max.max(dq.abs());
            q_err = q_err.max((dq - trace.q_l(k)[i]).abs());
        }
    }
    (f_err / f_max, q_err / q_max)
}

/// Largest |f̂ − f| over all channels for t in [from, to); NaN if anything is not finite.
fn error_envelope(run: &RunRecord, from: f64, to: f64) -> f64 {
    let mut e = 0.0f64;
    for r in run.records.iter().filter(|r| r.t >= from && r.t < to) {
        for i in 0..run.n {
            for d in [r.fhat_l[i] - r.f_l[i], r.fhat_a[i] - r.f_a[i]] {
                if !d.is_finite() || !r.q_l[i].is_finite() {
                    return f64::NAN;
                }
                e = e.max(d.abs());
            }
        }
    }
    e
}

#[test]
fn linear_loop_model_matches_the_nonlinear_loop_for_small_disturbances() {
    // Measured: 1.3e-9 (f̂) and 5.4e-9 (q_L) relative, both observer variants; the residue is
    // the nonlinearity at 1e-4 rad and RK4's truncation error.
    for obs in [false, true] {
        let (f, q) = linear_vs_nonlinear(&small_signal(obs, 10.0, 2.0));
        println!("use_disturbance_estimate = {obs}: f̂ {f:.2e}, q_L {q:.2e}");
        assert!(f < 1e-7 && q < 1e-7, "obs {obs}: {f:e} {q:e}");
    }
}

#[test]
fn linear_loop_model_matches_with_friction_actuator_lag_delay_and_model_mismatch() {
    for obs in [false, true] {
        let base = small_signal(obs, 30.0, 2.0);
        let mut viscous = base.clone();
        viscous.plant.friction.link_viscous_nms_rad = vec![0.5];
        viscous.plant.friction.motor_viscous_nms_rad = vec![0.3, 0.2];
        let mut lag_delay = base.clone();
        lag_delay.plant.actuator.lag_s = 0.002;
        lag_delay.plant.actuator.delay_periods = 1;
        let mut mismatch = base.clone();
        mismatch.plant.link_mass_kg = Some(vec![2.2, 1.9]);
        for (what, s, tol) in [
            ("viscous friction", &viscous, 1e-7),
            ("lag 2 ms + 1-period delay", &lag_delay, 1e-7),
            ("actual link masses differ", &mismatch, 1e-7),
        ] {
            let (f, q) = linear_vs_nonlinear(s);
            println!("{what}, obs {obs}: f̂ {f:.2e}, q_L {q:.2e}");
            assert!(f < tol && q < tol, "{what}, obs {obs}: {f:e} {q:e}");
        }
        // Coulomb friction F_c tanh(v / v_s) is linear only for |v| << v_s: 4e-7 measured.
        let mut coulomb = viscous.clone();
        coulomb.plant.friction.link_coulomb_nm = vec![0.01];
        coulomb.plant.friction.motor_coulomb_nm = vec![0.02];
        coulomb.plant.friction.coulomb_smoothing_rad_s = 0.05;
        let (f, q) = linear_vs_nonlinear(&coulomb);
        assert!(f < 1e-5 && q < 1e-5, "Coulomb, obs {obs}: {f:e} {q:e}");
        // Away from q = 0 (M_11 three times smaller at q_2 = 1.5) M(q) has a linear term in
        // δq (at q_2 = 0 it is quadratic), so the residue is second order: 1.7e-5 (f̂) and
        // 1.1e-4 (q_L) measured, ten times less at a tenth of the disturbance.
        let (f, q) = linear_vs_nonlinear(&small_signal_bent(obs, 10.0, 2.0));
        println!("set point q_2 = 1.5, obs {obs}: f̂ {f:.2e}, q_L {q:.2e}");
        assert!(f < 1e-4 && q < 3e-4, "bent, obs {obs}: {f:e} {q:e}");
    }
}

#[test]
fn a_gain_just_below_the_lower_end_is_refused_by_the_config_check() {
    let mut s = Scenario::paper_two_link();
    let d = Design::new(&s).unwrap();
    let w = gain_window(&s, &d, Postures::SetPoint);
    assert_eq!(w.lower_tight, d.ndo_c_bound_tight);
    assert!((w.lower_tight - 4.0).abs() < 1e-9 && (w.lower_paper - 4.0).abs() < 1e-12);
    let below = w.lower_tight * (1.0 - 1e-3);
    s.ndo.c = below;
    match Design::new(&s) {
        Err(DesignError::GainBelowBound { c, tight }) => {
            assert_eq!(c, below);
            assert_eq!(tight, w.lower_tight);
        }
        other => panic!("expected GainBelowBound, got {other:?}"),
    }
    let b = LoopBuilder::new(&s, &d);
    assert!(matches!(
        w.check(&b, below),
        Err(GainRejection::BelowBound { .. })
    ));
    s.ndo.c = w.lower_tight * (1.0 + 1e-3);
    assert!(Design::new(&s).is_ok());
    assert_eq!(w.check(&b, s.ndo.c), Ok(()));
}

/// Small-signal runs at 0.95 and 1.05 times the set-point upper end: decays vs grows.
fn check_upper_end_in_simulation(make: fn(bool, f64, f64) -> Scenario, obs: bool) -> f64 {
    let s = make(obs, 10.0, 10.0);
    let d = Design::new(&s).unwrap();
    let w = gain_window(&s, &d, Postures::SetPoint);
    let upper = w.upper.unwrap();
    let f0 = F_MOTOR2.abs();
    let inside = simulate(&make(obs, 0.95 * upper, 10.0), true).unwrap();
    let outside = simulate(&make(obs, 1.05 * upper, 10.0), true).unwrap();
    let (e_in, e_out) = (
        error_envelope(&inside, 8.0, 10.0),
        error_envelope(&outside, 8.0, 10.0),
    );
    println!("upper {upper:.2}: |f̂ − f| over [8, 10] s at 0.95x {e_in:.2e}, at 1.05x {e_out:.2e}");
    assert!(e_in < 1e-3 * f0, "0.95 x upper = {}: {e_in}", 0.95 * upper);
    assert!(e_out.is_nan() || e_out > 10.0 * f0, "1.05 x upper: {e_out}");
    upper
}

#[test]
fn a_gain_above_the_set_point_upper_end_diverges_in_simulation_and_below_converges() {
    // With the observer using f̂ the loop has a finite upper end at 1 kHz (324 at q = 0, 395
    // at q_2 = 1.5); the paper's observer has none below the scan cap.
    let u0 = check_upper_end_in_simulation(small_signal, true);
    assert!((u0 - 324.3).abs() < 0.5, "{u0}");
    let u1 = check_upper_end_in_simulation(small_signal_bent, true);
    assert!((u1 - 394.8).abs() < 0.5, "{u1}");
    for make in [small_signal, small_signal_bent] {
        let s = make(false, 10.0, 1.0);
        let d = Design::new(&s).unwrap();
        let w = gain_window(&s, &d, Postures::SetPoint);
        assert_eq!((w.upper, w.cap), (None, C_CAP));
        assert!(w.stable_at_lower);
    }
}

#[test]
fn the_upper_end_with_actuator_lag_and_delay_holds_in_simulation_too() {
    fn lagged(obs: bool, c: f64, secs: f64) -> Scenario {
        let mut s = small_signal(obs, c, secs);
        s.plant.actuator.lag_s = 0.002;
        s.plant.actuator.delay_periods = 1;
        s
    }
    let u = check_upper_end_in_simulation(lagged, true);
    assert!((u - 190.7).abs() < 0.5, "{u}");
}

/// The paper scenario (20 s from 1.5 rad, its disturbances) at gain c.
fn paper(obs: bool, c: f64) -> (Scenario, RunRecord) {
    let mut s = Scenario::paper_two_link();
    s.observer.use_disturbance_estimate = obs;
    s.ndo.c = c;
    let run = simulate(&s, true).unwrap();
    (s, run)
}

fn converged(run: &RunRecord) -> bool {
    run.steady_state_error(5.0, &[0.0; 2])
        .iter()
        .all(|e| *e < 0.05)
}

#[test]
fn paper_scenario_without_the_disturbance_feed_accepts_and_converges_at_100_300_500() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).unwrap();
    let w = gain_window(&s, &d, Postures::Path);
    // Finite only through the initial posture (1.5, 1.5), far above any useful gain.
    let upper = w.upper.unwrap();
    assert!(upper > 1e4, "{w:?}");
    assert_eq!(w.upper_at_set_point, None);
    let b = LoopBuilder::new(&s, &d);
    for c in [100.0, 300.0, 500.0] {
        assert_eq!(w.check(&b, c), Ok(()), "c = {c}");
        let (_, run) = paper(false, c);
        assert!(
            converged(&run),
            "c = {c}: {:?}",
            run.steady_state_error(5.0, &[0.0; 2])
        );
    }
}

#[test]
fn paper_scenario_with_the_disturbance_feed_converges_inside_its_window_and_diverges_above() {
    let (s, _) = paper(true, 10.0);
    let d = Design::new(&s).unwrap();
    let w = gain_window(&s, &d, Postures::Path);
    let upper = w.upper.unwrap();
    println!("{w:?}");
    // The estimator feeds f̂ at the measured posture (M(q_op) M(q)⁻¹ f̂_1), so no posture on
    // the way from x(0) = 1.5 rad is worse than the set point: its limit, c ≈ 324, holds.
    assert!((upper - 324.3).abs() < 0.5, "{upper}");
    assert_eq!(w.upper_at_set_point, Some(upper));
    let b = LoopBuilder::new(&s, &d);
    assert_eq!(w.check(&b, 0.95 * upper), Ok(()));
    assert!(matches!(
        w.check(&b, 1.05 * upper),
        Err(GainRejection::AboveLoopLimit { .. })
    ));
    // The full nonlinear paper run (20 s from 1.5 rad, its disturbances): inside the window
    // it converges with a transient estimate error of the size of the disturbances; above it
    // the loop diverges.
    let (_, inside) = paper(true, 0.95 * upper);
    assert!(
        converged(&inside),
        "{:?}",
        inside.steady_state_error(5.0, &[0.0; 2])
    );
    let e_in = error_envelope(&inside, 0.0, 1.0);
    assert!(e_in < 30.0, "|f̂ − f| over [0, 1] s: {e_in} N m");
    let (_, above) = paper(true, 1.05 * upper);
    // Just above the limit the loop leaves the set point: the estimate error grows by orders
    // of magnitude and the links end up far from it (or the run goes to NaN).
    let whole = error_envelope(&above, 0.0, 20.0);
    assert!(
        whole.is_nan() || (whole > 100.0 * e_in && !converged(&above)),
        "c = {}: |f̂ − f| up to {whole} N m, links {:?}",
        1.05 * upper,
        above.steady_state_error(5.0, &[0.0; 2])
    );
}

#[test]
fn ndo_error_eigenvalues_match_the_closed_form_for_two_links() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).unwrap();
    // Table 1 at q_2 = 0: M_11 = I1 + I2 + m1 Lc1² + m2 (L1² + Lc2² + 2 L1 Lc2), …
    let a = &s.arm;
    let (m2, l1, lc1, lc2) = (
        a.link_mass_kg[1],
        a.link_length_m[0],
        a.link_com_m[0],
        a.link_com_m[1],
    );
    let (i1, i2, m1) = (
        a.link_inertia_kgm2[0],
        a.link_inertia_kgm2[1],
        a.link_mass_kg[0],
    );
    let m11 = i1 + i2 + m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2);
    let m12 = i2 + m2 * (lc2 * lc2 + l1 * lc2);
    let m22 = i2 + m2 * lc2 * lc2;
    assert!((m11 - 21.333).abs() < 1e-3 && (m12 - 6.667).abs() < 1e-3);
    // A_low M⁻¹ = [[1,0],[1,1]] adj(M)/det: trace (M22 + M11 − M12)/det, determinant 1/det.
    let det = m11 * m22 - m12 * m12;
    let (tr, dt) = ((m22 + m11 - m12) / det, 1.0 / det);
    let disc = (tr * tr - 4.0 * dt).sqrt();
    let (lo, hi) = ((tr - disc) / 2.0, (tr + disc) / 2.0);
    let ev = link_error_eigenvalues(&d.model, &[0.0, 0.0]);
    assert!(
        (ev[0].re - lo).abs() < 1e-12 && (ev[1].re - hi).abs() < 1e-12,
        "{ev:?}"
    );
    assert!(ev.iter().all(|e| e.im == 0.0));
    assert!(
        (lo - 0.0605).abs() < 5e-4 && (hi - 1.337).abs() < 5e-3,
        "{lo} {hi}"
    );
    // Over the workspace: M(q_2) is largest at q_2 = 0, so that is the slowest posture.
    let r = ndo_error_eigenvalues(&d.model, 10.0, &[0.0, 0.0]);
    assert!((r.per_unit_c_min_re - lo).abs() < 1e-12);
    assert_eq!(r.q_at_min, vec![0.0, 0.0]);
    assert!((r.link_min_re - 10.0 * lo).abs() < 1e-12);
    assert!(r.link_max_re > 10.0 * hi && r.link_max_abs_im == 0.0);
    assert_eq!(r.postures, 72);
    for (rate, j) in r.motor_rates.iter().zip(d.model.motor_inertia()) {
        assert!((rate - 10.0 / j).abs() < 1e-12);
    }
}

#[test]
fn estimation_is_unbiased_for_constant_disturbances() {
    for obs in [false, true] {
        let mut s = Scenario::paper_two_link();
        s.observer.use_disturbance_estimate = obs;
        let d = Design::new(&s).unwrap();
        let m = LoopBuilder::new(&s, &d).at(10.0);
        let r = loop_response(&m, &frequency_grid(m.dt, 50));
        for ch in &r.channels {
            assert!(
                (ch.dc_gain - 1.0).abs() < 1e-9,
                "{}: {}",
                ch.channel,
                ch.dc_gain
            );
            // 0.01 rad/s is below every channel's bandwidth (link 1: 0.62 rad/s).
            assert!((ch.magnitude[0] - 1.0).abs() < 1e-3, "{}", ch.channel);
            assert!(
                ch.phase_deg[0].abs() < 2.0,
                "{}: {}",
                ch.channel,
                ch.phase_deg[0]
            );
        }
    }
}

#[test]
fn standalone_motor_channel_is_backward_euler_of_a_first_order_filter() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).unwrap();
    let b = LoopBuilder::new(&s, &d);
    let c = 25.0;
    let grid = frequency_grid(d.dt, 40);
    let r = standalone_response(&b, c, &grid);
    let g = d.dt * c / d.model.motor_inertia()[0];
    for (i, &w) in grid.iter().enumerate() {
        // T(z) = g / ((1 + g) z − 1), z = e^{jωh}.
        let (s_, c_) = (w * d.dt).sin_cos();
        let (re, im) = ((1.0 + g) * c_ - 1.0, (1.0 + g) * s_);
        let mag = g / re.hypot(im);
        let ph = -im.atan2(re);
        let ch = &r.channels[2];
        assert!(
            (ch.magnitude[i] - mag).abs() < 1e-12 * (1.0 + mag),
            "ω = {w}"
        );
        // Compared modulo 2π: at Nyquist the phase is ±π.
        let tau = std::f64::consts::TAU;
        let dphi = (ch.phase_deg[i].to_radians() - ph + tau / 2.0).rem_euclid(tau) - tau / 2.0;
        assert!(dphi.abs() < 1e-9, "ω = {w}: {dphi}");
    }
    // −3 dB of that closed form: |T|² = 1/2 ⇔ cos ωh = 1 − g² / (2 (1 + g)).
    let bw = (1.0 - g * g / (2.0 * (1.0 + g))).acos() / d.dt;
    let got = r.channels[2].bandwidth_rad_s.unwrap();
    assert!((got - bw).abs() < 1e-6 * bw, "{got} vs {bw}");
    // The loop's motor channel is close to it (the observer's speeds are not exact).
    let lb = bandwidth(&b.at(c), 2).unwrap();
    assert!((lb / bw - 1.0).abs() < 0.1, "{lb} vs {bw}");
}

#[test]
fn the_transfer_function_matches_a_sinusoidal_run_of_the_linear_loop() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).unwrap();
    let m = LoopBuilder::new(&s, &d).at(40.0);
    let (w, h) = (5.0, d.dt);
    let r = loop_response(&m, &[w]);
    // Sampled-and-held sine on link 2; after 10 s the transient is gone (slowest pole
    // 0.66 rad/s would need longer, but it is barely excited by f → f̂).
    let steps = 30_000;
    let trace = m.simulate(steps, |k, inp| inp[1] = (w * k as f64 * h).sin());
    let (mut a, mut b) = (0.0, 0.0);
    let from = 20_000;
    // Fundamental by correlation with sin and cos over whole periods.
    let period = (2.0 * std::f64::consts::PI / (w * h)).round() as usize;
    let n_per = (steps - from) / period * period;
    for k in from..from + n_per {
        let t = w * k as f64 * h;
        a += trace.f_hat(k)[1] * t.sin();
        b += trace.f_hat(k)[1] * t.cos();
    }
    let (a, b) = (2.0 * a / n_per as f64, 2.0 * b / n_per as f64);
    let (mag, ph) = (a.hypot(b), b.atan2(a).to_degrees());
    let ch = &r.channels[1];
    println!(
        "ω = 5: |T| {:.5} vs {mag:.5}, phase {:.3} vs {ph:.3}",
        ch.magnitude[0], ch.phase_deg[0]
    );
    assert!((mag / ch.magnitude[0] - 1.0).abs() < 2e-3);
    assert!((ph - ch.phase_deg[0]).abs() < 0.5);
}

#[test]
fn quantisation_variance_is_q_squared_over_12_plus_noise() {
    let mut s = Scenario::paper_two_link();
    assert_eq!(measurement_variance(&s), vec![0.0; 4]);
    s.plant.sensors.link_counts_per_rev = vec![131072.0];
    s.plant.sensors.motor_counts_per_rev = vec![4096.0, 8192.0];
    s.plant.sensors.motor_noise_rad = vec![1e-5];
    let v = measurement_variance(&s);
    let q_link = std::f64::consts::TAU / 131072.0;
    // Motor counts are per motor revolution: the joint-side step is 2π/(counts·N), N = 3.
    let q_m = |counts: f64| std::f64::consts::TAU / (counts * 3.0);
    let expect = [
        q_link * q_link / 12.0,
        q_link * q_link / 12.0,
        q_m(4096.0).powi(2) / 12.0 + 1e-10,
        q_m(8192.0).powi(2) / 12.0 + 1e-10,
    ];
    for (a, b) in v.iter().zip(expect) {
        assert!((a - b).abs() < 1e-15 * b, "{a} vs {b}");
    }
}

#[test]
fn noise_rms_from_the_lyapunov_equation_matches_a_monte_carlo_run() {
    let mut s = Scenario::paper_two_link();
    s.plant.sensors.link_counts_per_rev = vec![131072.0];
    s.plant.sensors.motor_counts_per_rev = vec![131072.0];
    let d = Design::new(&s).unwrap();
    let var = measurement_variance(&s);
    let b = LoopBuilder::new(&s, &d);
    for (c, seed) in [(10.0, 7), (80.0, 8)] {
        let m = b.at(c);
        let rms = m.fhat_noise_rms(&var).unwrap();
        // Uniform white noise of the same variance (half-width √(3 var)), seeded.
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let half: Vec<f64> = var.iter().map(|v| (3.0 * v).sqrt()).collect();
        let (steps, burn) = (200_000, 20_000);
        let trace = m.simulate(steps, |_, w| {
            for i in 0..4 {
                w[4 + i] = rng.gen_range(-half[i]..half[i]);
            }
        });
        for (i, expect) in rms.iter().enumerate() {
            let ms: f64 = (burn..steps)
                .map(|k| trace.f_hat(k)[i].powi(2))
                .sum::<f64>();
            let mc = (ms / (steps - burn) as f64).sqrt();
            // 180 000 correlated samples: ±2.5 % seen over seeds; 5 % allowed.
            assert!(
                (mc / expect - 1.0).abs() < 0.05,
                "c {c} ch {i}: {mc} vs {expect}"
            );
        }
    }
    // The Lyapunov solution itself: X = A X Aᵀ + Q to round-off.
    let m = b.at(10.0);
    let q = faer::Mat::<f64>::identity(m.layout.dim, m.layout.dim);
    let x = dlyap(&m.a, &q).unwrap();
    let res = &x - &m.a * &x * m.a.transpose() - &q;
    assert!(res.norm_max() < 1e-9 * x.norm_max());
    // And it refuses an unstable loop.
    let unstable = faer::Mat::<f64>::identity(3, 3) * 1.01;
    assert!(dlyap(&unstable, &faer::Mat::identity(3, 3)).is_none());
}

#[test]
fn poles_are_stable_and_the_loop_radius_is_consistent() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).unwrap();
    let m = LoopBuilder::new(&s, &d).at(10.0);
    let p = poles(&d, &m);
    assert_eq!((p.lqr.len(), p.observer.len()), (8, 8));
    assert!(p.lqr.iter().chain(&p.observer).all(|e| e.re < 0.0));
    assert_eq!(p.loop_discrete.len(), m.layout.dim);
    assert!((p.loop_spectral_radius - m.spectral_radius()).abs() < 1e-12);
    assert!(p.loop_spectral_radius < 1.0);
    // The loop's slowest pole is the slower of the NDO's slowest link mode and the LQR's
    // slowest pole (−0.665 ± 0.47i rad/s), mapped by exp(λ dt): at c = 10 the NDO's
    // (c · 0.0603 = 0.603 rad/s), at c = 100 the LQR's.
    let decay = |rho: f64| -rho.ln() / d.dt;
    let ndo_slow = ndo_error_eigenvalues(&d.model, 10.0, &d.x_op[..2]).link_min_re;
    assert!(
        (decay(p.loop_spectral_radius) / ndo_slow - 1.0).abs() < 1e-3,
        "{p:?}"
    );
    let lqr_slow = p.lqr.iter().map(|e| -e.re).fold(f64::INFINITY, f64::min);
    let rho100 = LoopBuilder::new(&s, &d).at(100.0).spectral_radius();
    assert!(
        (decay(rho100) / lqr_slow - 1.0).abs() < 1e-3,
        "{rho100} vs {lqr_slow}"
    );
}

#[test]
fn propose_c_reaches_the_target_bandwidth_with_the_smallest_gain() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).unwrap();
    let b = LoopBuilder::new(&s, &d);
    let w = gain_window(&s, &d, Postures::Path);
    let ws = ndo_error_eigenvalues(&d.model, s.ndo.c, &d.x_op[..2]);
    let p = propose_c(&b, &w, &ws, 3.0, Basis::LoopBandwidth).unwrap();
    assert!(p.achieved_rad_s >= 3.0 && slowest_link_bandwidth(&b, p.c) >= 3.0);
    assert!(slowest_link_bandwidth(&b, p.c / 1.002) < 3.0, "{p:?}");
    assert!(p.c > w.lower() && p.c < w.upper.unwrap_or(f64::INFINITY));
    // Workspace basis: exactly linear in c.
    let q = propose_c(&b, &w, &ws, 3.0, Basis::WorkspaceEigenvalue).unwrap();
    assert!(
        (q.c * ws.per_unit_c_min_re / 3.0 - 1.0).abs() < 2e-3,
        "{q:?}"
    );
    // A target the window cannot reach, and a nonsense one.
    let mut fed = s.clone();
    fed.observer.use_disturbance_estimate = true;
    let df = Design::new(&fed).unwrap();
    let bf = LoopBuilder::new(&fed, &df);
    let wf = gain_window(&fed, &df, Postures::Path);
    match propose_c(&bf, &wf, &ws, 50.0, Basis::LoopBandwidth) {
        Err(TuningError::TargetAboveWindow {
            upper, reachable, ..
        }) => {
            assert_eq!(Some(upper), wf.upper);
            assert!(reachable < 50.0);
        }
        other => panic!("expected TargetAboveWindow, got {other:?}"),
    }
    assert_eq!(
        propose_c(&b, &w, &ws, -1.0, Basis::LoopBandwidth),
        Err(TuningError::BadTarget(-1.0))
    );
}

/// An n-link copy of the paper's arm with matching weights.
fn n_link(n: usize) -> Scenario {
    let mut s = small_signal(true, 10.0, 1.0);
    let a = &mut s.arm;
    a.n_links = n;
    for v in [
        &mut a.link_mass_kg,
        &mut a.link_length_m,
        &mut a.link_com_m,
        &mut a.link_inertia_kgm2,
        &mut a.joint_stiffness_nm_rad,
        &mut a.motor_inertia_kgm2,
        &mut a.gear_ratio,
    ] {
        *v = vec![v[0]; n];
    }
    s.x0 = vec![0.0; 4 * n];
    s.x_hat0 = vec![0.0; 4 * n];
    s.lqr.q_diag = vec![20.0; 4 * n];
    s.lqr.r_diag = vec![1.0; n];
    s.observer.w_diag = [vec![0.0; 2 * n], vec![50.0; 2 * n]].concat();
    s.observer.v_diag = vec![1e-8; 2 * n];
    let mut link = vec![vec![]; n];
    link[0] = vec![DisturbanceTerm::Constant { value: F_LINK1 }];
    let mut motor = vec![vec![]; n];
    if n > 1 {
        motor[1] = vec![DisturbanceTerm::Constant { value: F_MOTOR2 }];
    }
    s.disturbance.link = link;
    s.disturbance.motor = motor;
    s
}

#[test]
fn the_loop_model_holds_for_one_and_three_links() {
    for n in [1usize, 3] {
        let mut s = n_link(n);
        // A gain above this arm's tight bound (which grows with n).
        s.ndo.allow_gain_below_bound = true;
        let tight = Design::new(&s).unwrap().ndo_c_bound_tight;
        s.ndo.allow_gain_below_bound = false;
        s.ndo.c = 2.0 * tight + 10.0;
        let d = Design::new(&s).unwrap();
        let m = LoopBuilder::new(&s, &d).at(s.ndo.c);
        assert!(m.is_stable(), "n = {n}");
        let run = simulate(&s, true).unwrap();
        let trace = m.simulate(run.records.len(), |_, w| {
            w[0] = F_LINK1;
            if n > 1 {
                w[n + 1] = F_MOTOR2;
            }
        });
        let mut err = 0.0f64;
        let mut top = 0.0f64;
        for (k, r) in run.records.iter().enumerate() {
            for i in 0..n {
                for (nl, lin) in [
                    (r.fhat_l[i], trace.f_hat(k)[i]),
                    (r.fhat_a[i], trace.f_hat(k)[n + i]),
                ] {
                    err = err.max((nl - lin).abs());
                    top = top.max(nl.abs());
                }
            }
        }
        assert!(err < 1e-6 * top, "n = {n}: {err} of {top}");
        let ws = ndo_error_eigenvalues(&d.model, s.ndo.c, &d.x_op[..n]);
        assert_eq!(ws.postures, if n == 1 { 1 } else { 36 * 36 });
        assert!(ws.per_unit_c_min_re > 0.0);
    }
}

/// RMS per channel of the f̂ the sensors add to the paper run at gain c over [10, 20] s: the
/// run with `sensors` minus the same run with exact sensors (same disturbances and start).
fn sensor_noise_in_paper_run(c: f64, sensors: &SensorConfig) -> (Vec<f64>, Vec<f64>) {
    let mut s = Scenario::paper_two_link();
    s.ndo.c = c;
    let clean = simulate(&s, true).unwrap();
    s.plant.sensors = sensors.clone();
    let noisy = simulate(&s, true).unwrap();
    let d = Design::new(&s).unwrap();
    let predicted = LoopBuilder::new(&s, &d)
        .at(c)
        .fhat_noise_rms(&measurement_variance(&s))
        .unwrap();
    let from = 10_000;
    let mut sq = [0.0; 4];
    for (a, b) in clean.records[from..].iter().zip(&noisy.records[from..]) {
        let diff = [
            a.fhat_l[0] - b.fhat_l[0],
            a.fhat_l[1] - b.fhat_l[1],
            a.fhat_a[0] - b.fhat_a[0],
            a.fhat_a[1] - b.fhat_a[1],
        ];
        for (q, d) in sq.iter_mut().zip(diff) {
            *q += d * d;
        }
    }
    let n = (clean.records.len() - from) as f64;
    (predicted, sq.iter().map(|q| (q / n).sqrt()).collect())
}

#[test]
fn noise_rms_prediction_holds_in_the_nonlinear_loop() {
    // White Gaussian encoder noise (realism.rs) through the nonlinear paper run: measured
    // within 2 % of the Lyapunov figure at c = 10 and 80.
    let noise = SensorConfig {
        link_noise_rad: vec![2e-5],
        motor_noise_rad: vec![2e-5],
        seed: 3,
        ..SensorConfig::default()
    };
    for c in [10.0, 80.0] {
        let (pred, got) = sensor_noise_in_paper_run(c, &noise);
        println!("noise, c = {c}: predicted {pred:.4?}, nonlinear run {got:.4?}");
        for (p, g) in pred.iter().zip(&got) {
            assert!((g / p - 1.0).abs() < 0.05, "c {c}: {got:?} vs {pred:?}");
        }
    }
    // 17-bit quantisation alone: its error is not white (the arm moves less than a step per
    // sample much of the time), so the white q²/12 model is only approximate: 4-14 % seen.
    let quant = SensorConfig {
        link_counts_per_rev: vec![131072.0],
        motor_counts_per_rev: vec![131072.0],
        ..SensorConfig::default()
    };
    let (pred, got) = sensor_noise_in_paper_run(10.0, &quant);
    println!("17-bit quantisation, c = 10: predicted {pred:.4?}, nonlinear run {got:.4?}");
    for (p, g) in pred.iter().zip(&got) {
        assert!((g / p - 1.0).abs() < 0.25, "{got:?} vs {pred:?}");
    }
}
