//! Live changes swapped into a running estimator and controller: the state carries over, so a
//! swap to the same design changes nothing, and a swap to a new one starts from where the
//! old one was.

use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::live::LiveParam;
use arm_control::stack::{Controller, Estimator, Plant};
use arm_control::MAX_STATES;
use shared_types::MAX_LINKS;

/// Runs the paper's loop in process for `cycles`, swapping estimator and controller for ones
/// built from `swap` (scenario, design) at cycle `at`. Returns every cycle's (x̃, f̂, u).
fn run(
    cycles: u64,
    swap: Option<(u64, &Scenario, &Design)>,
) -> Vec<([f64; MAX_STATES], [f64; 2 * MAX_LINKS], [f64; MAX_LINKS])> {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).expect("paper design");
    let n = s.n();
    let mut plant = Plant::new(&s);
    let mut est = Estimator::new(&d, &s);
    let mut ctl = Controller::new(&d, true);
    let mut u = [0.0; MAX_LINKS];
    let mut out = Vec::new();
    for k in 0..cycles {
        if let Some((at, s2, d2)) = swap {
            if k == at {
                let mut e2 = Estimator::new(d2, s2);
                e2.take_state_from(&est);
                est = e2;
                let mut c2 = Controller::new(d2, s2.ndo.compensation);
                c2.take_state_from(&ctl);
                ctl = c2;
            }
        }
        let mut y = [0.0; 2 * MAX_LINKS];
        plant.measure(&mut y);
        let e = *est.step(&y[..2 * n], &u[..n]);
        u = ctl.step(&e.x_tilde[..4 * n], &e.f_hat[..2 * n]).u;
        out.push((e.x_tilde, e.f_hat, u));
        plant.step(&u[..n]);
    }
    out
}

#[test]
fn swapping_in_the_same_design_changes_nothing() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).expect("paper design");
    let plain = run(3000, None);
    let swapped = run(3000, Some((1500, &s, &d)));
    assert_eq!(plain, swapped);
}

#[test]
fn a_new_gain_changes_the_loop_from_its_cycle_on_without_a_jump() {
    let s = Scenario::paper_two_link();
    let c = LiveParam::change(&s, "ndo.c", "30").expect("valid");
    let plain = run(20_000, None);
    let swapped = run(20_000, Some((2000, &c.scenario, &c.design)));
    assert_eq!(
        plain[..2000],
        swapped[..2000],
        "nothing changes before the cycle"
    );
    assert_ne!(
        plain[2000].1, swapped[2000].1,
        "the new gain acts at its cycle"
    );
    // No jump: the first estimate with the new gain is near the last one with the old.
    for i in 0..4 {
        let step = (swapped[2000].1[i] - swapped[1999].1[i]).abs();
        assert!(step < 0.5, "f̂[{i}] jumped by {step} N m at the switch");
    }
    // And the loop still regulates: after the paper's 20 s the link angles are near the
    // setpoint, as with the old gain.
    for r in [&plain, &swapped] {
        let last = r.last().expect("cycles").0;
        assert!(
            last[0].abs() < 0.1 && last[1].abs() < 0.1,
            "{:?}",
            &last[..2]
        );
    }
}

#[test]
fn a_new_setpoint_moves_the_arm_there() {
    let s = Scenario::paper_two_link();
    let c = LiveParam::change(&s, "lqr.setpoint_rad", "0.2,0.3").expect("valid");
    let swapped = run(20_000, Some((2000, &c.scenario, &c.design)));
    let plain = run(20_000, None);
    let last = swapped.last().expect("cycles").0;
    assert!(
        (last[0] - 0.2).abs() < 0.1,
        "link 1 at {} after the change",
        last[0]
    );
    assert!((last[1] - 0.3).abs() < 0.1, "link 2 at {}", last[1]);
    let stayed = plain.last().expect("cycles").0;
    assert!(
        (stayed[1] - 0.3).abs() > 0.2,
        "without it link 2 is at {}",
        stayed[1]
    );
}

#[test]
fn switching_compensation_off_removes_the_disturbance_estimate_from_the_command() {
    let s = Scenario::paper_two_link();
    let d = Design::new(&s).expect("paper design");
    let c = LiveParam::change(&s, "ndo.compensation", "off").expect("valid");
    let swapped = run(3000, Some((1500, &c.scenario, &c.design)));
    // u = u_c after the switch: recompute u_c from the same x̃ with a compensation-free
    // controller of the same design.
    let mut lqr = Controller::new(&d, false);
    let (x, f, u) = swapped[2000];
    let u_c = lqr.step(&x[..8], &f[..4]).u;
    assert_eq!(u[..2], u_c[..2]);
    let mut with = Controller::new(&d, true);
    let (x, f, u) = swapped[1000];
    assert_eq!(u[..2], with.step(&x[..8], &f[..4]).u[..2]);
}
