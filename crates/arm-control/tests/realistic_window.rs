#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! The design tool's window for the realistic arm (`config/paper_realistic_tuned.toml`:
//! quantised, noisy encoders, friction, a torque limit, a current-loop lag, and the observer fed
//! with f̂, which gives the loop its finite upper end) against the in-process simulator: the
//! whole scenario (its disturbances, from its initial posture) at 0.95 and 1.05 times the
//! window's upper end.

use std::path::Path;

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::record::RunRecord;
use arm_control::sim::simulate;
use arm_control::tuning::{gain_window, Postures};

fn realistic() -> Scenario {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper_realistic_tuned.toml");
    Scenario::from_file(&p).unwrap()
}

/// RMS of the cycle-to-cycle change of the command over t >= `from` [N m]: what a sampled-loop
/// oscillation shows and a regulated arm tracking slow disturbances does not. Infinite if any
/// value is not finite.
fn command_ripple(run: &RunRecord, from: f64) -> f64 {
    let rows: Vec<_> = run.records.iter().filter(|r| r.t >= from).collect();
    let mut sum = 0.0;
    let mut count = 0usize;
    for w in rows.windows(2) {
        for i in 0..run.n {
            let d = w[1].u[i] - w[0].u[i];
            if !d.is_finite() {
                return f64::INFINITY;
            }
            sum += d * d;
            count += 1;
        }
    }
    (sum / count as f64).sqrt()
}

/// Cycles in t >= `from` at which a joint's command sits at the drive's torque limit.
fn saturated(run: &RunRecord, from: f64, limit: f64) -> usize {
    run.records
        .iter()
        .filter(|r| r.t >= from && r.u[..run.n].iter().any(|u| u.abs() >= limit - 1e-9))
        .count()
}

#[test]
fn the_realistic_window_holds_in_simulation_at_095_and_105_of_its_upper_end() {
    let s = realistic();
    let d = Design::new(&s).unwrap();
    let w = gain_window(&s, &d, Postures::Path);
    let upper = w.upper.unwrap();
    // The figure the README quotes for this arm at 1 kHz.
    assert!((upper - 311.0).abs() < 1.0, "{w:?}");
    let limit = s.plant.actuator.torque_limit_nm[0];
    let run_at = |c: f64| {
        let mut s = realistic();
        s.ndo.c = c;
        simulate(&s, true).unwrap()
    };
    let inside = run_at(0.95 * upper);
    let outside = run_at(1.05 * upper);
    let last = 15.0; // the last 5 s of the 20 s run
    let (r_in, r_out) = (
        command_ripple(&inside, last),
        command_ripple(&outside, last),
    );
    let (sat_in, sat_out) = (
        saturated(&inside, last, limit),
        saturated(&outside, last, limit),
    );
    let (sse_in, sse_out) = (
        inside.steady_state_error(5.0, &[0.0; 2]),
        outside.steady_state_error(5.0, &[0.0; 2]),
    );
    let (rms_in, rms_out) = (inside.ndo_rms_error(10.0), outside.ndo_rms_error(10.0));
    println!(
        "upper {upper:.1}; over the last 5 s at 0.95x / 1.05x: command ripple {r_in:.3e} / \
         {r_out:.3e} N m, cycles at the torque limit {sat_in} / {sat_out}, steady-state error \
         {sse_in:?} / {sse_out:?}, NDO RMS {rms_in:?} / {rms_out:?}"
    );
    // Inside: it converges (the paper's 0.02 rad and better), the command stays off the drive's
    // limit, and the estimate follows the disturbances.
    assert!(sse_in.iter().all(|e| *e < 0.02), "{sse_in:?}");
    assert_eq!(sat_in, 0);
    assert!(
        rms_in.iter().all(|e| e.is_finite() && *e < 5.0),
        "{rms_in:?}"
    );
    // Outside: a limit cycle against the torque limit, the estimate off by many times more.
    assert!(sat_out > 100, "{sat_out}");
    assert!(
        r_out > 4.0 * r_in,
        "ripple inside {r_in:e}, outside {r_out:e}"
    );
    for (i, o) in rms_in.iter().zip(&rms_out) {
        assert!(
            o.is_nan() || *o >= 5.0 * i,
            "NDO RMS inside {rms_in:?}, outside {rms_out:?}"
        );
    }
}
