#![allow(clippy::unwrap_used)]
//! "No allocation of our own per cycle", in the real processes over real iceoryx2: each of
//! the three (driver, estimator, controller) measures what iceoryx2 allocates per loan on its
//! own publisher before its loop, and its summary subtracts that measured figure, not an
//! assumed one, from the allocations of its loop thread. A lockstep run (deterministic) must
//! leave nothing per cycle in each: what is left are a few dozen allocations once, at the
//! loop's start (the first tick's, or a stage's while it waits for its first input; their
//! number depends on how long the wait was, not on the run's length), far below one per
//! cycle. With a test hook that makes each loop allocate once per cycle, the figure is 1, so
//! the check sees an allocation of ours.

mod common;

use std::time::Duration;

use arm_schema::{LoopCost, Role};
use common::{driver_summary, scenario_with, serial, stage_summary, start_stack, tmp};

const CYCLES: u64 = 3000;

/// More than the one-off allocations at a loop's start (tens), far fewer than `CYCLES`.
const ONE_OFF: i64 = 150;

/// The three processes' loop costs after a lockstep run of `CYCLES` with `extra` for all.
fn costs(name: &str, extra: &[&str]) -> [(&'static str, LoopCost, u64); 3] {
    let _s = serial();
    let d = tmp(name);
    let cfg = scenario_with(&d, 20.0, &[]);
    let cycles = CYCLES.to_string();
    let driver = [extra, &["--cycles", &cycles]].concat();
    let (mut e, mut c, mut p) = start_stack(
        &cfg,
        &format!("alloc_{name}"),
        &d,
        "lockstep",
        extra,
        extra,
        &driver,
    );
    p.wait_ok(Duration::from_secs(60));
    e.wait_ok(Duration::from_secs(10));
    c.wait_ok(Duration::from_secs(10));
    let log = p.log_text();
    assert!(
        log.contains("iceoryx2's allocations per loan, measured before the loop"),
        "{log}"
    );
    let drv = driver_summary(&d);
    let est = stage_summary(&d, Role::Estimator);
    let ctl = stage_summary(&d, Role::Controller);
    [
        ("driver", drv.process, drv.cycles),
        ("estimator", est.process, est.cycles),
        ("controller", ctl.process, ctl.cycles),
    ]
}

#[test]
fn each_process_allocates_nothing_of_its_own_per_cycle_by_a_measured_count() {
    for (who, cost, cycles) in costs("none", &[]) {
        eprintln!("{who}: {cost:?}");
        assert!(cost.alloc_counting, "{who}: {cost:?}");
        assert!(cycles >= CYCLES, "{who} ran {cycles} cycles");
        // iceoryx2 does allocate per loan (one `Arc` in 0.10): the measured figure is not 0.
        assert!(cost.allocs_in_iceoryx2_loan >= cycles, "{who}: {cost:?}");
        // Ours: the one-off start-up allocations only. An allocation every cycle, or every
        // few, would be thousands here.
        let own = cost.loop_thread_allocs as i64 - cost.allocs_in_iceoryx2_loan as i64;
        assert!(
            own >= 0,
            "{who}: fewer than iceoryx2's measured loans: {cost:?}"
        );
        assert!(
            own < ONE_OFF,
            "{who}: {own} allocations of ours in {cycles} cycles: {cost:?}"
        );
        assert!(cost.own_allocs_per_cycle < 0.05, "{who}: {cost:?}");
    }
}

#[test]
fn an_allocation_of_ours_in_each_cycle_shows_as_one_per_cycle() {
    for (who, cost, cycles) in costs("hook", &["--alloc-per-cycle-for-test"]) {
        eprintln!("{who}: {cost:?}");
        assert!(cycles >= CYCLES, "{who} ran {cycles} cycles");
        let own = cost.own_allocs_per_cycle;
        assert!(
            (own - 1.0).abs() < 0.05,
            "{who}: {own} own per cycle: {cost:?}"
        );
    }
}
