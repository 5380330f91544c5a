#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
#![allow(clippy::needless_range_loop)]
//! The realistic plant (`[plant.sensors]`, `[plant.friction]`, `[plant.actuator]`) against
//! closed forms: the encoder step and its error variance q²/12, the noise variance σ², friction
//! decay laws, the actuator's lag and delay; then the NDO estimating friction in closed loop,
//! determinism for a seed, and the config errors.

use arm_control::config::{
    ActuatorConfig, ConfigError, DisturbanceConfig, FrictionConfig, Scenario, SensorConfig,
    PAPER_TWO_LINK_TOML,
};
use arm_control::model::ArmModel;
use arm_control::realism::{quantise, Actuator, Encoders, Friction};
use arm_control::record::RunRecord;
use arm_control::sim::simulate;
use arm_control::stack::Plant;
use arm_control::MAX_STATES;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared_types::MAX_LINKS;
use std::f64::consts::TAU;

/// A one-link arm: its inertia M = I + m L_c² is constant, so link friction has closed forms.
const ONE_LINK_TOML: &str = r#"
name = "one_link"
x0 = [0.0, 0.0, 0.0, 0.0]
x_hat0 = [0.0, 0.0, 0.0, 0.0]
[arm]
n_links = 1
link_mass_kg = [2.0]
link_length_m = [2.0]
link_com_m = [1.0]
link_inertia_kgm2 = [0.6667]
joint_stiffness_nm_rad = [5000.0]
motor_inertia_kgm2 = [0.1]
gear_ratio = [3.0]
[timing]
rate_hz = 1000.0
duration_s = 2.0
[lqr]
q_diag = [20.0, 20.0, 20.0, 20.0]
r_diag = [1.0]
[observer]
w_diag = [0.0, 0.0, 50.0, 50.0]
v_diag = [1e-8, 1e-8]
[ndo]
c = 10.0
max_joint_speed_rad_s = [1.0]
"#;

fn checked(s: Scenario) -> Scenario {
    s.validate().unwrap();
    s
}

/// The paper's arm with no `[disturbance]` terms.
fn undisturbed_paper() -> Scenario {
    let mut s = Scenario::paper_two_link();
    s.disturbance = DisturbanceConfig::default();
    s
}

/// An arm whose joints are (numerically) not coupled: the motor moves under its own torque
/// and friction only (spring torque ≤ 1e-12 N m for the displacements of these tests).
fn decoupled(mut s: Scenario) -> Scenario {
    s.arm.joint_stiffness_nm_rad = vec![1e-12; s.n()];
    s
}

/// Friction on every joint: link viscous and Coulomb, motor viscous and Coulomb, v_s = 0.01.
fn friction(link_b: f64, link_fc: f64, motor_b: f64, motor_fc: f64) -> FrictionConfig {
    FrictionConfig {
        link_viscous_nms_rad: vec![link_b],
        link_coulomb_nm: vec![link_fc],
        motor_viscous_nms_rad: vec![motor_b],
        motor_coulomb_nm: vec![motor_fc],
        coulomb_smoothing_rad_s: 0.01,
    }
}

fn run_steps(plant: &mut Plant, u: &[f64], cycles: u64) {
    for _ in 0..cycles {
        plant.step(u);
    }
}

// ---------------------------------------------------------------- 1. quantisation

#[test]
fn quantised_position_is_a_multiple_of_the_step_and_its_error_has_variance_q2_over_12() {
    let cfg = SensorConfig {
        link_counts_per_rev: vec![4096.0],
        motor_counts_per_rev: vec![1000.0, 250.0],
        ..SensorConfig::default()
    };
    let gear = [3.0, 5.0];
    let enc = Encoders::new(&cfg, 2, &gear);
    // Link: 2π/counts; motor: counts per motor revolution, N motor turns per joint turn.
    let q = [
        TAU / 4096.0,
        TAU / 4096.0,
        TAU / (1000.0 * 3.0),
        TAU / (250.0 * 5.0),
    ];
    for ch in 0..4 {
        assert_eq!(enc.step_size(ch), q[ch], "channel {ch}");
    }
    let samples = 100_000;
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut sum_e2 = [0.0; 4];
    let mut x = [0.0; 2 * MAX_LINKS];
    let mut y = [0.0; 2 * MAX_LINKS];
    for k in 0..samples {
        for v in x.iter_mut().take(4) {
            *v = rng.gen_range(-4.0..4.0);
        }
        enc.measure(k, &x, &mut y);
        for ch in 0..4 {
            let m = y[ch] / q[ch];
            assert!(
                (m - m.round()).abs() < 1e-9,
                "ch {ch}: {} / {}",
                y[ch],
                q[ch]
            );
            let e = y[ch] - x[ch];
            assert!(e.abs() <= 0.5 * q[ch] * (1.0 + 1e-9), "ch {ch}: error {e}");
            sum_e2[ch] += e * e;
        }
    }
    for ch in 0..4 {
        // e uniform on [−q/2, q/2]: E e² = q²/12, Var e² = q⁴/80 − q⁴/144 = q⁴/180.
        let mean = sum_e2[ch] / samples as f64;
        let expected = q[ch] * q[ch] / 12.0;
        let se = q[ch] * q[ch] / (180.0 * samples as f64).sqrt();
        assert!(
            (mean - expected).abs() < 5.0 * se,
            "ch {ch}: mean e² {mean} vs q²/12 = {expected} (5 SE = {})",
            5.0 * se
        );
    }
    assert_eq!(quantise(0.26, 0.1), 0.30000000000000004); // 0.1·round(2.6)
    assert_eq!(quantise(-0.24, 0.1), -0.2);
}

#[test]
fn simulated_run_logs_and_estimates_from_the_quantised_positions() {
    let mut s = paper_short(0.5);
    s.plant.sensors.link_counts_per_rev = vec![131072.0];
    s.plant.sensors.motor_counts_per_rev = vec![2048.0];
    let s = checked(s);
    let run = simulate(&s, true).unwrap();
    let (ql, qa) = (TAU / 131072.0, TAU / (2048.0 * 3.0));
    let mut moved = 0;
    for r in &run.records {
        for i in 0..2 {
            for (v, q) in [(r.q_l[i], ql), (r.q_a[i], qa)] {
                assert!(((v / q) - (v / q).round()).abs() < 1e-6, "t={} {v}", r.t);
            }
        }
        moved += usize::from(r.q_l[0] != run.records[0].q_l[0]);
    }
    assert!(moved > 100, "the arm moved in the log");
    // The run is not the ideal one: the estimator saw the quantised positions.
    let ideal = simulate(&paper_short(0.5), true).unwrap();
    assert_ne!(bits(&ideal), bits(&run));
}

// ---------------------------------------------------------------- 2. noise

fn noisy(seed: u64, link: f64, motor: f64) -> Encoders {
    let cfg = SensorConfig {
        link_noise_rad: vec![link],
        motor_noise_rad: if motor > 0.0 { vec![motor] } else { vec![] },
        seed,
        ..SensorConfig::default()
    };
    Encoders::new(&cfg, 2, &[3.0, 3.0])
}

#[test]
fn noise_has_the_configured_variance_and_depends_only_on_seed_cycle_and_channel() {
    let (sl, sm) = (1e-3, 2e-4);
    let enc = noisy(7, sl, sm);
    let x = [0.3, -0.2, 0.1, 0.4, 0.0, 0.0, 0.0, 0.0];
    let samples = 40_000u64;
    let mut sum = [0.0; 4];
    let mut sum2 = [0.0; 4];
    let mut cross = 0.0;
    let mut y = [0.0; 2 * MAX_LINKS];
    let mut again = [0.0; 2 * MAX_LINKS];
    let link_only = noisy(7, sl, 0.0);
    let mut lo = [0.0; 2 * MAX_LINKS];
    for k in 0..samples {
        enc.measure(k, &x, &mut y);
        // Reading twice in a cycle gives the same sample.
        enc.measure(k, &x, &mut again);
        assert_eq!(y, again);
        // Channel 0's noise does not depend on whether other channels draw noise.
        link_only.measure(k, &x, &mut lo);
        assert_eq!(lo[0].to_bits(), y[0].to_bits());
        assert_eq!(lo[2], x[2], "no motor noise configured");
        for ch in 0..4 {
            let n = y[ch] - x[ch];
            sum[ch] += n;
            sum2[ch] += n * n;
        }
        cross += (y[0] - x[0]) * (y[1] - x[1]);
    }
    let nf = samples as f64;
    let sigma = [sl, sl, sm, sm];
    for ch in 0..4 {
        let mean = sum[ch] / nf;
        let var = sum2[ch] / nf - mean * mean;
        let s2 = sigma[ch] * sigma[ch];
        // Gaussian: SE of the mean σ/√N, of the variance σ²√(2/(N−1)).
        assert!(
            mean.abs() < 5.0 * sigma[ch] / nf.sqrt(),
            "ch {ch} mean {mean}"
        );
        assert!(
            (var - s2).abs() < 5.0 * s2 * (2.0 / (nf - 1.0)).sqrt(),
            "ch {ch}: variance {var} vs σ² {s2}"
        );
    }
    // Channels independent: correlation within 5/√N of 0.
    let rho = cross / nf / (sl * sl);
    assert!(rho.abs() < 5.0 / nf.sqrt(), "correlation {rho}");
}

#[test]
fn same_seed_repeats_the_noise_and_another_seed_changes_it() {
    let x = [0.0; 2 * MAX_LINKS];
    let seq = |enc: &Encoders| -> Vec<u64> {
        let mut y = [0.0; 2 * MAX_LINKS];
        (0..500)
            .flat_map(|k| {
                enc.measure(k, &x, &mut y);
                y[..4].iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            })
            .collect()
    };
    let a = seq(&noisy(1, 1e-3, 1e-3));
    assert_eq!(a, seq(&noisy(1, 1e-3, 1e-3)));
    let b = seq(&noisy(2, 1e-3, 1e-3));
    let same = a.iter().zip(&b).filter(|(p, q)| p == q).count();
    assert_eq!(same, 0, "seed 2 repeats {same} samples of seed 1");
    // Cycles differ from each other too.
    assert_ne!(a[..4], a[4..8]);
}

// ---------------------------------------------------------------- 3. friction

#[test]
fn friction_torque_is_viscous_plus_smooth_coulomb() {
    let cfg = FrictionConfig {
        link_viscous_nms_rad: vec![1.0, 2.0],
        link_coulomb_nm: vec![0.5],
        motor_viscous_nms_rad: vec![3.0],
        motor_coulomb_nm: vec![0.0, 4.0],
        coulomb_smoothing_rad_s: 0.1,
    };
    let f = Friction::new(&cfg, 2);
    assert!(f.is_active());
    let (b, fc) = ([1.0, 2.0, 3.0, 3.0], [0.5, 0.5, 0.0, 4.0]);
    for ch in 0..4 {
        for v in [-2.0, -0.1, 0.0, 0.03, 0.1, 1.0] {
            let expect = b[ch] * v + fc[ch] * (v / 0.1f64).tanh();
            assert_eq!(f.torque(ch, v), expect, "ch {ch} v {v}");
            assert_eq!(f.torque(ch, -v), -f.torque(ch, v), "odd");
        }
    }
    // At v = v_s the Coulomb part is tanh(1) = 76 % of F_c.
    assert!((f.torque(3, 0.1) - 0.3 - 4.0 * 0.761_594_155_955_764_9).abs() < 1e-12);
    // Off by default: nothing is subtracted.
    let off = Friction::new(&FrictionConfig::default(), 2);
    assert!(!off.is_active());
    let mut d = [1.5; 2 * MAX_LINKS];
    off.subtract(&[9.0; MAX_STATES], &mut d);
    assert_eq!(d, [1.5; 2 * MAX_LINKS]);
}

#[test]
fn viscous_friction_decays_speed_exponentially_on_each_side() {
    let mut s = decoupled(Scenario::from_toml_str(ONE_LINK_TOML).unwrap());
    let (bl, bm) = (1.5, 2.0);
    s.plant.friction.link_viscous_nms_rad = vec![bl];
    s.plant.friction.motor_viscous_nms_rad = vec![bm];
    let (v_l, v_m) = (0.8, -1.2);
    s.x0 = vec![0.0, 0.0, v_l, v_m];
    let s = checked(s);
    // Link: M = I + m L_c² = 0.6667 + 2; motor: J = N² J_m = 0.9.
    let (m, j) = (0.6667 + 2.0, 9.0 * 0.1);
    let mut plant = Plant::new(&s);
    for k in 1..=2000u64 {
        plant.step(&[0.0]);
        let t = k as f64 * 1e-3;
        let x = plant.state();
        let (el, em) = (v_l * (-bl * t / m).exp(), v_m * (-bm * t / j).exp());
        assert!((x[2] - el).abs() < 1e-10, "t={t}: link {} vs {el}", x[2]);
        assert!((x[3] - em).abs() < 1e-10, "t={t}: motor {} vs {em}", x[3]);
    }
    // And the reported true disturbance is −τ_f at the current speeds.
    let mut f = [0.0; 2 * MAX_LINKS];
    plant.disturbance(&mut f);
    let x = plant.state();
    assert_eq!((f[0], f[1]), (-bl * x[2], -bm * x[3]));
}

#[test]
fn smooth_coulomb_friction_follows_its_closed_form() {
    // J v' = −F_c tanh(v/v_s) ⇒ sinh(v/v_s) = sinh(v0/v_s) e^{−F_c t / (J v_s)}.
    let mut s = decoupled(undisturbed_paper());
    let (fc, vs, v0) = (1.0, 0.5, 2.0);
    s.plant.friction.motor_coulomb_nm = vec![fc];
    s.plant.friction.coulomb_smoothing_rad_s = vs;
    s.x0 = vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, v0, -v0];
    let s = checked(s);
    let j = 0.9;
    let mut plant = Plant::new(&s);
    for k in 1..=3000u64 {
        plant.step(&[0.0, 0.0]);
        let t = k as f64 * 1e-3;
        let v = vs * ((v0 / vs).sinh() * (-fc * t / (j * vs)).exp()).asinh();
        let x = plant.state();
        assert!((x[6] - v).abs() < 1e-9, "t={t}: {} vs {v}", x[6]);
        assert!((x[7] + v).abs() < 1e-9, "t={t}: {} vs {}", x[7], -v);
    }
}

#[test]
fn friction_makes_the_free_arm_lose_energy_monotonically() {
    let mut s = undisturbed_paper();
    s.plant.friction = friction(0.5, 0.2, 1.0, 0.3);
    s.x0 = vec![0.5, -0.3, 0.52, -0.31, 1.0, -2.0, 0.5, 0.7];
    let s = checked(s);
    let model = ArmModel::new(&s.actual_arm());
    let mut plant = Plant::new(&s);
    let e0 = model.energy(&plant.state()[..8]);
    let mut last = e0;
    for k in 0..5000 {
        plant.step(&[0.0, 0.0]);
        let e = model.energy(&plant.state()[..8]);
        // dE/dt = −Σ v τ_f(v) ≤ 0; allow RK4's own energy error (1e-10 relative per step).
        assert!(
            e <= last + 1e-10 * e0,
            "cycle {k}: energy rose {last} → {e}"
        );
        last = e;
    }
    assert!(last < 0.5 * e0, "friction dissipated: {e0} → {last}");
    // The same arm without friction keeps its energy: the loss is the friction's.
    let mut ideal = s.clone();
    ideal.plant.friction = FrictionConfig::default();
    let mut p = Plant::new(&ideal);
    run_steps(&mut p, &[0.0, 0.0], 5000);
    let e1 = model.energy(&p.state()[..8]);
    assert!(((e1 - e0) / e0).abs() < 1e-6, "{e0} → {e1}");
}

// ---------------------------------------------------------------- 4. actuator

fn actuator(limit: Vec<f64>, lag_s: f64, delay_periods: u32) -> Actuator {
    let cfg = ActuatorConfig {
        torque_limit_nm: limit,
        lag_s,
        delay_periods,
    };
    Actuator::new(&cfg, 2, 1e-3)
}

fn delivered(a: &Actuator, tau: f64) -> [f64; 2] {
    let mut out = [0.0; MAX_LINKS];
    a.delivered_at(tau, &mut out);
    [out[0], out[1]]
}

#[test]
fn saturation_clamps_per_joint() {
    let mut a = actuator(vec![1.0, 2.0], 0.0, 0);
    assert!(a.is_active());
    for (u, expect) in [
        ([5.0, -5.0], [1.0, -2.0]),
        ([-0.5, 1.5], [-0.5, 1.5]),
        ([-1.0, 2.0], [-1.0, 2.0]),
        ([-7.0, 9.0], [-1.0, 2.0]),
    ] {
        a.command(&u);
        assert_eq!(delivered(&a, 0.0), expect, "u = {u:?}");
        assert_eq!(delivered(&a, 1e-3), expect);
        a.finish();
    }
    assert!(!actuator(vec![], 0.0, 0).is_active(), "ideal by default");
}

#[test]
fn the_estimator_gets_the_accepted_torque_so_saturation_does_not_wind_the_ndo_up() {
    // The paper run asks for ~30 N m in its first seconds; a 22 N m drive limit binds there (the steady state needs 20).
    let mut s = Scenario::paper_two_link();
    s.ndo.c = 150.0;
    s.plant.actuator.torque_limit_nm = vec![22.0];
    let s = checked(s);
    let plant = Plant::new(&s);
    let mut acc = [0.0; 2];
    plant.accepted_torque(&[40.0, -3.0], &mut acc);
    assert_eq!(acc, [22.0, -3.0]);
    let run = simulate(&s, true).unwrap();
    let peak = |from: f64, to: f64| {
        run.records
            .iter()
            .filter(|r| r.t >= from && r.t < to)
            .flat_map(|r| r.u[..2].iter().map(|u| u.abs()))
            .fold(0.0, f64::max)
    };
    // Fed the command instead, the NDO would read command − limit as a motor disturbance,
    // and its compensation would push the command further out (to 230 N m in this run). With
    // the accepted torque the command stays of the size the loop needs.
    assert!(
        peak(0.0, 2.0) > 22.0,
        "the limit must bind: {}",
        peak(0.0, 2.0)
    );
    assert!(
        peak(0.0, 20.0) < 60.0,
        "command peak {} N m",
        peak(0.0, 20.0)
    );
    assert!(run
        .steady_state_error(5.0, &[0.0; 2])
        .iter()
        .all(|e| *e < 0.05));
}

#[test]
fn lag_step_response_is_one_minus_exp_at_every_sample_and_stage() {
    let t_lag = 0.02;
    let mut a = actuator(vec![], t_lag, 0);
    for k in 0..200u64 {
        a.command(&[1.0, -2.0]);
        for tau in [0.0, 0.25e-3, 0.5e-3, 1e-3] {
            let t = k as f64 * 1e-3 + tau;
            let r = 1.0 - (-t / t_lag).exp();
            let d = delivered(&a, tau);
            assert!((d[0] - r).abs() < 1e-12, "t={t}: {} vs {r}", d[0]);
            assert!((d[1] + 2.0 * r).abs() < 1e-12, "t={t}");
        }
        a.finish();
    }
}

#[test]
fn delay_shifts_the_command_by_exactly_one_period() {
    let mut a = actuator(vec![], 0.0, 1);
    let mut last = [0.0, 0.0]; // u_{−1} = 0
    for k in 0..50 {
        let u = [k as f64 + 1.0, -(k as f64) * 0.5];
        a.command(&u);
        assert_eq!(delivered(&a, 0.0), last, "cycle {k}");
        assert_eq!(delivered(&a, 1e-3), last);
        a.finish();
        last = u;
    }
}

#[test]
fn plant_integrates_the_delivered_torque() {
    // A free motor (no spring, no friction): J q̇_a(t) = ∫ delivered torque.
    let base = checked(decoupled(undisturbed_paper()));
    let with = |cfg: ActuatorConfig| {
        let mut s = base.clone();
        s.x0 = vec![0.0; 8];
        s.plant.actuator = cfg;
        Plant::new(&checked(s))
    };
    let (j, dt, t_lag) = (0.9, 1e-3, 0.02);
    let mut lag = with(ActuatorConfig {
        lag_s: t_lag,
        ..ActuatorConfig::default()
    });
    let mut delay = with(ActuatorConfig {
        delay_periods: 1,
        ..ActuatorConfig::default()
    });
    let mut sat = with(ActuatorConfig {
        torque_limit_nm: vec![0.5],
        ..ActuatorConfig::default()
    });
    for k in 1..=100u64 {
        lag.step(&[1.0, 1.0]);
        delay.step(&[1.0, 1.0]);
        sat.step(&[2.0, -2.0]);
        let t = k as f64 * dt;
        let impulse = t - t_lag * (1.0 - (-t / t_lag).exp());
        assert!((j * lag.state()[6] - impulse).abs() < 1e-12, "lag t={t}");
        assert!(
            (j * delay.state()[6] - (t - dt)).abs() < 1e-12,
            "delay t={t}"
        );
        assert!((j * sat.state()[6] - 0.5 * t).abs() < 1e-12, "sat t={t}");
        assert!((j * sat.state()[7] + 0.5 * t).abs() < 1e-12, "sat t={t}");
    }
}

// ---------------------------------------------------------------- 5. the NDO sees friction

fn friction_only(c: f64) -> RunRecord {
    let mut s = undisturbed_paper();
    s.plant.friction = friction(1.0, 0.5, 2.0, 1.0);
    s.ndo.c = c;
    s.ndo.compensation = true;
    s.timing.duration_s = 5.0;
    simulate(&checked(s), true).unwrap()
}

/// Per channel (links then motors): RMS(f − f̂) / RMS(f) over t in [t0, t1].
fn relative_ndo_error(run: &RunRecord, t0: f64, t1: f64) -> Vec<f64> {
    let mut err = [0.0; 4];
    let mut mag = [0.0; 4];
    for r in run.records.iter().filter(|r| r.t >= t0 && r.t <= t1) {
        let f = [r.f_l[0], r.f_l[1], r.f_a[0], r.f_a[1]];
        let h = [r.fhat_l[0], r.fhat_l[1], r.fhat_a[0], r.fhat_a[1]];
        for ch in 0..4 {
            err[ch] += (f[ch] - h[ch]).powi(2);
            mag[ch] += f[ch] * f[ch];
        }
    }
    (0..4).map(|ch| (err[ch] / mag[ch]).sqrt()).collect()
}

#[test]
fn ndo_estimates_friction_as_the_only_disturbance() {
    // The paper's arm regulated from q = 1.5 rad with compensation on; the only thing the
    // nominal model leaves out is friction (link b = 1, F_c = 0.5; motor b = 2, F_c = 1).
    let run = friction_only(100.0);
    // The reported truth is the friction torque −τ_f(q̇).
    for r in &run.records {
        for i in 0..2 {
            let tl = r.dq_l[i] + 0.5 * (r.dq_l[i] / 0.01).tanh();
            let tm = 2.0 * r.dq_a[i] + (r.dq_a[i] / 0.01).tanh();
            assert!((r.f_l[i] + tl).abs() < 1e-12 && (r.f_a[i] + tm).abs() < 1e-12);
        }
    }
    // Over [1, 5] s the arm moves at 0.1-0.8 rad/s and friction is 0.5-2 N m. With c = 100 the
    // slow eigenvalue of the link error dynamics c A M⁻¹ is about 6 rad/s, so a friction
    // changing at |ḟ| ≈ 0.2 N m/s is followed with a lag of about 0.2/6 ≈ 0.03 N m (4 %);
    // the motor block (c/J ≈ 110 rad/s) is ten times faster. Tolerance: 10 % of the RMS
    // friction in every channel.
    let rel = relative_ndo_error(&run, 1.0, 5.0);
    println!("c = 100: RMS(f − f̂)/RMS(f) per channel over [1, 5] s: {rel:?}");
    for (ch, e) in rel.iter().enumerate() {
        assert!(*e < 0.10, "channel {ch}: relative RMS error {e}");
    }
    // Friction was significant there (the test is not comparing zeros).
    let w: Vec<_> = run.records.iter().filter(|r| r.t >= 1.0).collect();
    assert!(w.iter().all(|r| r.t > 4.5 || r.f_a[0].abs() > 1.0));
    // The tolerance discriminates: the paper's c = 10 (slow eigenvalue 0.6 rad/s) lags by
    // about a third of link 1's friction.
    let slow = relative_ndo_error(&friction_only(10.0), 1.0, 5.0);
    assert!(slow[0] > 0.10, "c = 10 link 1: {}", slow[0]);
}

// ---------------------------------------------------------------- determinism, off = ideal

fn bits(run: &RunRecord) -> Vec<u64> {
    run.records
        .iter()
        .flat_map(|r| {
            [
                r.q_l, r.q_a, r.dq_l, r.dq_a, r.f_l, r.f_a, r.fhat_l, r.fhat_a, r.u,
            ]
            .into_iter()
            .flat_map(|a| a[..2].to_vec())
            .map(f64::to_bits)
        })
        .collect()
}

/// The paper scenario cut to `duration_s`.
fn paper_short(duration_s: f64) -> Scenario {
    let mut s = Scenario::paper_two_link();
    s.timing.duration_s = duration_s;
    s
}

/// The paper scenario with every realism knob turned on.
fn realistic(seed: u64) -> Scenario {
    let mut s = paper_short(1.0);
    s.plant.sensors = SensorConfig {
        link_counts_per_rev: vec![131072.0],
        motor_counts_per_rev: vec![4096.0],
        link_noise_rad: vec![1e-5],
        motor_noise_rad: vec![2e-5],
        seed,
    };
    s.plant.friction = friction(1.0, 0.5, 2.0, 1.0);
    s.plant.actuator = ActuatorConfig {
        torque_limit_nm: vec![150.0],
        lag_s: 0.5e-3,
        delay_periods: 1,
    };
    checked(s)
}

#[test]
fn realistic_run_repeats_for_a_seed_and_changes_with_it() {
    let a = simulate(&realistic(3), true).unwrap();
    assert_eq!(bits(&a), bits(&simulate(&realistic(3), true).unwrap()));
    assert_ne!(bits(&a), bits(&simulate(&realistic(4), true).unwrap()));
    assert!(a.records.iter().all(|r| r.q_l[0].is_finite()));
}

#[test]
fn realism_sections_present_but_off_give_the_ideal_run_bit_for_bit() {
    let ideal = simulate(&paper_short(1.0), true).unwrap();
    let text = format!(
        "{PAPER_TWO_LINK_TOML}\n[plant.sensors]\nseed = 99\nlink_noise_rad = [0.0]\n\
         [plant.friction]\nlink_viscous_nms_rad = [0.0]\n\
         [plant.actuator]\nlag_s = 0.0\ndelay_periods = 0\n"
    );
    let mut s = Scenario::from_toml_str(&text).unwrap();
    s.timing.duration_s = 1.0;
    assert_eq!(bits(&ideal), bits(&simulate(&s, true).unwrap()));
}

// ---------------------------------------------------------------- 6. config errors

fn with_section(section: &str, body: &str) -> Result<Scenario, ConfigError> {
    Scenario::from_toml_str(&format!(
        "{PAPER_TWO_LINK_TOML}\n[plant.{section}]\n{body}\n"
    ))
}

fn out_of_range(section: &str, body: &str, field: &str, value: f64, allowed: &str) {
    let e = with_section(section, body).unwrap_err();
    match &e {
        ConfigError::OutOfRange {
            field: f,
            value: v,
            allowed: a,
        } => {
            assert_eq!((f.as_str(), *a), (field, allowed), "{body}");
            assert!(v.to_bits() == value.to_bits() || (v.is_nan() && value.is_nan()));
        }
        other => panic!("{body}: expected OutOfRange, got {other:?}"),
    }
    assert!(e.to_string().contains(field), "{e}");
}

#[test]
fn bad_realism_values_are_rejected_naming_field_value_and_range() {
    let cases: [(&str, &str, &str, f64, &str); 14] = [
        (
            "sensors",
            "link_counts_per_rev = [1.0]",
            "plant.sensors.link_counts_per_rev[0]",
            1.0,
            ">= 2",
        ),
        (
            "sensors",
            "motor_counts_per_rev = [4096.0, inf]",
            "plant.sensors.motor_counts_per_rev[1]",
            f64::INFINITY,
            ">= 2",
        ),
        (
            "sensors",
            "link_noise_rad = [-1e-6]",
            "plant.sensors.link_noise_rad[0]",
            -1e-6,
            ">= 0",
        ),
        (
            "sensors",
            "motor_noise_rad = [nan]",
            "plant.sensors.motor_noise_rad[0]",
            f64::NAN,
            ">= 0",
        ),
        (
            "friction",
            "link_viscous_nms_rad = [1.0, -2.0]",
            "plant.friction.link_viscous_nms_rad[1]",
            -2.0,
            ">= 0",
        ),
        (
            "friction",
            "link_coulomb_nm = [-0.5]",
            "plant.friction.link_coulomb_nm[0]",
            -0.5,
            ">= 0",
        ),
        (
            "friction",
            "motor_viscous_nms_rad = [-1.0]",
            "plant.friction.motor_viscous_nms_rad[0]",
            -1.0,
            ">= 0",
        ),
        (
            "friction",
            "motor_coulomb_nm = [inf]",
            "plant.friction.motor_coulomb_nm[0]",
            f64::INFINITY,
            ">= 0",
        ),
        (
            "friction",
            "coulomb_smoothing_rad_s = 0.0",
            "plant.friction.coulomb_smoothing_rad_s",
            0.0,
            "> 0",
        ),
        (
            "actuator",
            "torque_limit_nm = [0.0]",
            "plant.actuator.torque_limit_nm[0]",
            0.0,
            "> 0",
        ),
        (
            "actuator",
            "torque_limit_nm = [10.0, -1.0]",
            "plant.actuator.torque_limit_nm[1]",
            -1.0,
            "> 0",
        ),
        (
            "actuator",
            "lag_s = -0.001",
            "plant.actuator.lag_s",
            -0.001,
            ">= 0",
        ),
        (
            "actuator",
            "lag_s = inf",
            "plant.actuator.lag_s",
            f64::INFINITY,
            ">= 0",
        ),
        (
            "actuator",
            "delay_periods = 2",
            "plant.actuator.delay_periods",
            2.0,
            "0 or 1",
        ),
    ];
    for (section, body, field, value, allowed) in cases {
        out_of_range(section, body, field, value, allowed);
    }
}

#[test]
fn realism_lists_need_one_or_n_entries_and_known_keys() {
    let e = with_section("sensors", "link_counts_per_rev = [1.0, 2.0, 3.0]").unwrap_err();
    assert_eq!(
        e,
        ConfigError::LengthMismatch {
            field: "plant.sensors.link_counts_per_rev".into(),
            len: 3,
            n: 2,
            expected: 2
        }
    );
    let e = with_section("friction", "motor_coulomb_nm = [1.0, 1.0, 1.0]").unwrap_err();
    assert!(
        e.to_string().contains("plant.friction.motor_coulomb_nm"),
        "{e}"
    );
    let e = with_section("actuator", "lag = 0.1").unwrap_err();
    assert!(
        matches!(e, ConfigError::Parse(ref m) if m.contains("lag")),
        "{e}"
    );
    // A full realistic section set parses.
    let ok = with_section(
        "sensors",
        "link_counts_per_rev = [131072.0]\nmotor_counts_per_rev = [4096.0, 2048.0]\n\
         link_noise_rad = [1e-5]\nseed = 3\n[plant.friction]\nmotor_viscous_nms_rad = [2.0]\n\
         [plant.actuator]\ntorque_limit_nm = [150.0]\nlag_s = 0.001\ndelay_periods = 1",
    )
    .unwrap();
    assert_eq!(ok.plant.actuator.delay_periods, 1);
    assert_eq!(ok.plant.sensors.motor_counts_per_rev, vec![4096.0, 2048.0]);
}
