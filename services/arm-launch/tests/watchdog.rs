#![allow(clippy::unwrap_used)]
//! The watchdog's rule as `docs/safety.md` and the driver contract word it, on the real
//! processes over real iceoryx2: after the last applied command, the 20th tick in a row
//! without a fresh one (`safety.command_timeout_periods` = 20) is the first in the safe
//! state, and 19 in a row are tolerated.
//!
//! The controller's publisher fails exactly N consecutive sends (`--fail-sends-for-test`),
//! so exactly N ticks in a row get no command, without stopping anything else. Judged on
//! `driver.csv` row by row against the rule, so a tick the host happened to make miss next to
//! the injected ones (a realtime run) is counted as the rule counts it, not as a failure.

mod common;

use std::path::Path;
use std::time::Duration;

use arm_schema::{Fault, Role, StopReason};
use common::{csv_rows, driver_summary, scenario_with, serial, stage_summary, start_stack, tmp};

/// The paper scenario's `safety.command_timeout_periods`.
const TIMEOUT_PERIODS: usize = 20;

/// The controller's first failing send (its send attempt = its input's index).
const FROM: usize = 500;

/// The ticks whose command the controller did not send, from its own log (row i of
/// `controller.csv` is its send attempt i), and the driver's rows.
struct Run {
    rows: Vec<std::collections::HashMap<String, f64>>,
    silent: Vec<usize>,
}

fn run_with_lost_commands(lost: usize, domain: &str) -> (Run, arm_schema::DriverSummary) {
    let _s = serial();
    let d = tmp(&format!("watchdog-{lost}"));
    let cfg = scenario_with(&d, 20.0, &[]);
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(
        text.contains(&format!("command_timeout_periods = {TIMEOUT_PERIODS}")),
        "the test assumes the paper scenario's watchdog"
    );
    let fail: Vec<String> = (FROM..FROM + lost).map(|k| k.to_string()).collect();
    let fail = fail.join(",");
    let (mut est, mut ctl, mut driver) = start_stack(
        &cfg,
        domain,
        &d,
        "realtime",
        &[],
        &["--fail-sends-for-test", &fail],
        &["--cycles", "1500"],
    );
    driver.wait_ok(Duration::from_secs(60));
    est.wait(Duration::from_secs(10));
    ctl.wait(Duration::from_secs(10));
    let c = stage_summary(&d, Role::Controller);
    assert_eq!(c.send_failures, lost as u64, "{c:#?}");
    let silent = silent_ticks(&d, lost);
    let rows = csv_rows(&d.join("driver.csv"));
    assert_eq!(rows.len(), 1500);
    for &k in &silent {
        assert_ne!(
            rows[k]["cmd_seq"], k as f64,
            "tick {k} applied a command never sent"
        );
    }
    (Run { rows, silent }, driver_summary(&d))
}

/// The seqs of the controller's failed send attempts.
fn silent_ticks(d: &Path, lost: usize) -> Vec<usize> {
    let ctl = csv_rows(&d.join("controller.csv"));
    ctl[FROM..FROM + lost]
        .iter()
        .map(|r| r["seq"] as usize)
        .collect()
}

fn applied(r: &std::collections::HashMap<String, f64>) -> bool {
    r["cmd_seq"] == r["seq"]
}

fn safe(r: &std::collections::HashMap<String, f64>) -> bool {
    r["flags"] as u32 & 2 == 2
}

/// Checks the rule on every row: the count of ticks in a row without a fresh applied
/// command never reaches the timeout outside the safe state, and the first safe tick is
/// the one that reaches it. Returns that tick.
fn first_safe_by_the_rule(rows: &[std::collections::HashMap<String, f64>]) -> Option<usize> {
    let mut run = 0;
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r["seq"], k as f64);
        if safe(r) {
            assert_eq!(
                run + 1,
                TIMEOUT_PERIODS,
                "tick {k} is safe after {run} held ticks, not {}",
                TIMEOUT_PERIODS - 1
            );
            return Some(k);
        }
        if applied(r) {
            run = 0;
        } else {
            run += 1;
            assert!(
                run < TIMEOUT_PERIODS,
                "tick {k}: {run} in a row without a fresh command and not safe"
            );
        }
    }
    None
}

#[test]
fn twenty_commands_lost_in_a_row_put_the_20th_tick_in_the_safe_state() {
    let (run, s) = run_with_lost_commands(TIMEOUT_PERIODS, "wdg_twenty");
    let silent = &run.silent;
    let stop = s.safe_stop.clone().unwrap_or_else(|| panic!("{s:#?}"));
    eprintln!("silent ticks {silent:?}; {stop:?}");
    assert_eq!(stop.fault, Fault::StaleCommand, "{stop:?}");
    assert_eq!(s.stop_reason, StopReason::Completed);
    let first = first_safe_by_the_rule(&run.rows).expect("a safe tick");
    assert_eq!(first as u64, stop.cycle);
    assert_eq!(stop.cycle - stop.last_good_cycle, TIMEOUT_PERIODS as u64);
    assert_eq!(stop.stale_ticks, TIMEOUT_PERIODS as u64);
    let held = run.rows[stop.last_good_cycle as usize + 1..first].len();
    assert_eq!(held, TIMEOUT_PERIODS - 1, "held ticks before the safe one");
    let last_silent = *silent.last().unwrap();
    assert!(first <= last_silent, "{first} after the silent ticks");
    if applied(&run.rows[silent[0] - 1]) && silent.windows(2).all(|w| w[1] == w[0] + 1) {
        // The usual case: nothing else missed, so exactly the 20th silent tick.
        assert_eq!(first, last_silent);
    }
}

#[test]
fn nineteen_commands_lost_in_a_row_are_held_and_the_run_goes_on() {
    let lost = TIMEOUT_PERIODS - 1;
    let (run, s) = run_with_lost_commands(lost, "wdg_nineteen");
    let silent = &run.silent;
    let first = first_safe_by_the_rule(&run.rows);
    assert_eq!(
        first.map(|k| k as u64),
        s.safe_stop.as_ref().map(|x| x.cycle)
    );
    let (before, after) = (silent[0] - 1, silent[lost - 1] + 1);
    let alone = applied(&run.rows[before])
        && applied(&run.rows[after])
        && silent.windows(2).all(|w| w[1] == w[0] + 1);
    if alone {
        // The 19 alone: held, then answered again, and no safe state at all.
        assert!(s.safe_stop.is_none(), "{:?}", s.safe_stop);
        for &k in silent {
            assert_eq!(run.rows[k]["cmd_seq"], before as f64, "tick {k} holds");
            assert_eq!(run.rows[k]["flags"] as u32 & 3, 1, "tick {k}: a miss");
        }
    } else {
        eprintln!("a tick next to the silent ones missed too; judged by the rule alone");
    }
    assert!(s.deadline_misses >= lost as u64, "{s:#?}");
}
