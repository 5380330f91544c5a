#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
#![allow(clippy::needless_range_loop)]
//! The paper's section 5 scenario through the in-process loop: NDO on vs off, disturbance
//! estimates, determinism.

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::disturbance::DisturbanceTerm;
use arm_control::record::RunRecord;
use arm_control::sim::{simulate, simulate_with};
use std::sync::OnceLock;

fn runs() -> &'static (RunRecord, RunRecord) {
    static RUNS: OnceLock<(RunRecord, RunRecord)> = OnceLock::new();
    RUNS.get_or_init(|| {
        let s = Scenario::paper_two_link();
        let d = Design::new(&s).unwrap();
        (simulate_with(&s, &d, true), simulate_with(&s, &d, false))
    })
}

#[test]
fn ndo_cuts_steady_state_link_error_at_least_tenfold() {
    let (on, off) = runs();
    let e_on = on.steady_state_error(5.0, &[0.0; 2]);
    let e_off = off.steady_state_error(5.0, &[0.0; 2]);
    println!("steady-state error with NDO {e_on:?}, without {e_off:?}");
    for i in 0..2 {
        assert!(
            e_on[i] * 10.0 <= e_off[i],
            "link {}: {} vs {}",
            i + 1,
            e_on[i],
            e_off[i]
        );
    }
    // Without the NDO the error is set by the LQR loop's DC gain from the constant parts of the
    // disturbance; see `no_ndo_offset_equals_independent_dc_gain` for that figure.
    assert!(e_off.iter().all(|e| *e > 0.3), "{e_off:?}");
}

#[test]
fn arm_regulates_from_1_5_rad_and_disturbance_estimates_track() {
    let (on, _) = runs();
    assert_eq!(on.records.len(), 20_000);
    let first = &on.records[0];
    assert_eq!((first.q_l[0], first.q_l[1]), (1.5, 1.5));
    // f̂(0) = 0 (the NDO starts at zero), then tracks f.
    assert_eq!((first.fhat_l[0], first.fhat_a[1]), (0.0, 0.0));
    let rms = on.ndo_rms_error(10.0);
    println!("NDO RMS error (links, motors): {rms:?}");
    // With c = 10 the link block of the NDO error dynamics, c A M⁻¹ (eq. 22), has eigenvalues
    // of about 13 and 0.6 rad/s at q = 0: the slow one cannot follow link 1's 5 sin(2t), so
    // its RMS error is near the sine's RMS (3.5 N m); the step on link 2 and both motors'
    // signals (fast motor block c/J = 11 rad/s) are tracked much closer.
    assert!(rms[0] < 3.5, "link 1: {}", rms[0]);
    for (ch, e) in rms.iter().enumerate().skip(1) {
        assert!(*e < 1.6, "channel {ch}: rms {e}");
    }
}

#[test]
fn ndo_estimates_still_reported_with_compensation_off() {
    let (_, off) = runs();
    let rms = off.ndo_rms_error(10.0);
    assert!(rms[0] < 3.5 && rms[1..].iter().all(|e| *e < 1.6), "{rms:?}");
    assert!(off.records.iter().any(|r| r.fhat_l[0].abs() > 5.0));
}

#[test]
fn two_runs_are_bit_identical() {
    let mut s = Scenario::paper_two_link();
    s.timing.duration_s = 1.0;
    let a = simulate(&s, true).unwrap();
    let b = simulate(&s, true).unwrap();
    assert_eq!(a.records, b.records);
}

#[test]
fn ndo_estimate_of_constant_disturbances_converges() {
    let mut s = Scenario::paper_two_link();
    s.timing.duration_s = 8.0;
    let c = |v| vec![DisturbanceTerm::Constant { value: v }];
    s.disturbance.link = vec![c(6.0), c(-4.0)];
    s.disturbance.motor = vec![c(2.5), c(-3.0)];
    for ndo in [true, false] {
        let run = simulate(&s, ndo).unwrap();
        let last = run.records.last().unwrap();
        let want = [6.0, -4.0, 2.5, -3.0];
        let got = [
            last.fhat_l[0],
            last.fhat_l[1],
            last.fhat_a[0],
            last.fhat_a[1],
        ];
        for (w, g) in want.iter().zip(&got) {
            assert!(
                (w - g).abs() < 0.02 * w.abs(),
                "ndo={ndo}: want {want:?}, got {got:?}"
            );
        }
    }
}

#[test]
fn no_ndo_offset_equals_independent_dc_gain() {
    // crates/arm-control/fixtures/dc_gain.py (scipy): with g = 0 the static offset under constant
    // disturbances f = [10, 8, 0, 3] N m is the DC gain of the linear loop (LQR on measured
    // positions and observer speeds, eq. 50): q_L = [0.84545, 1.13767] rad.
    let mut s = Scenario::paper_two_link();
    s.timing.duration_s = 30.0;
    let c = |v| vec![DisturbanceTerm::Constant { value: v }];
    s.disturbance.link = vec![c(10.0), c(8.0)];
    s.disturbance.motor = vec![c(0.0), c(3.0)];
    let run = simulate(&s, false).unwrap();
    let last = run.records.last().unwrap();
    let want = [0.84545, 1.13767];
    for i in 0..2 {
        assert!(
            (last.q_l[i] - want[i]).abs() < 1e-4,
            "link {}: {} vs {}",
            i + 1,
            last.q_l[i],
            want[i]
        );
    }
    // With the NDO the offset shrinks more than tenfold. It does not vanish: the observer is
    // driven by the applied torque and does not see the disturbance, so its speed estimates
    // keep a small static bias that the LQR acts on (see docs/results.md, "What we found").
    let run_ndo = simulate(&s, true).unwrap();
    let l = run_ndo.records.last().unwrap();
    for i in 0..2 {
        assert!(
            l.q_l[i].abs() * 10.0 < want[i],
            "link {}: {}",
            i + 1,
            l.q_l[i]
        );
    }
}
