//! `arm-check-driver` against the simulated arm (`arm-driver-sim`, debug build): every
//! behavioural clause passes, the timing clauses are measured and reported, and drivers that
//! break a clause fail exactly that clause.
//!
//! The timing clauses (`rate_and_jitter`, `rate_without_commands`) measure how the host
//! scheduled the driver as much as the driver: on a VM whose host pauses a vCPU for
//! milliseconds now and then, a period can be long however good the driver. So the suite
//! runs the check with `--timing report` and asserts only that they were evaluated and
//! reported with their figures; `scripts/check-driver.sh` and `scripts/bench.sh` measure
//! them for a person to
//! judge against the host's jitter. The behavioural clauses are judged by order and count,
//! with bounds a stalled host still meets.
//!
//! Needs the service binaries next to the checker: `scripts/test.sh` runs
//! `cargo build --workspace --bins` first.

mod common;

use std::os::unix::fs::PermissionsExt as _;

use common::{bin_dir, check, serial, tmp, Check};

const ALL_CLAUSES: [&str; 16] = [
    "rate_and_jitter",
    "sequence_gaps",
    "timestamps_monotonic",
    "sample_headers",
    "commands_applied",
    "safe_state_on_stale_command",
    "safe_stop_in_summary",
    "rate_without_commands",
    "rejects_nan",
    "rejects_inf",
    "rejects_over_limit",
    "clamps_over_limit",
    "rearm",
    "shutdown_sigint",
    "shutdown_sigterm",
    "refuses_wrong_contract_version",
];

const TIMING_CLAUSES: [&str; 2] = ["rate_and_jitter", "rate_without_commands"];

fn require_driver() {
    assert!(
        bin_dir().join("arm-driver-sim").is_file(),
        "{} missing: run `cargo build --workspace --bins` first (scripts/test.sh does)",
        bin_dir().join("arm-driver-sim").display()
    );
}

/// `failing` failed, `passing` passed, and so the check exits 1.
fn assert_fails_only(c: &Check, failing: &str, passing: &str) {
    assert!(!c.passed(failing), "{}", c.text());
    assert!(c.passed(passing), "{}", c.text());
    assert_eq!(c.code(), Some(1), "{}", c.text());
}

#[test]
fn simulated_arm_passes_every_behavioural_clause_and_reports_the_timing_clauses() {
    require_driver();
    let _serial = serial();
    let dir = tmp("sim-all");
    // At SCHED_FIFO 20, as the launcher runs the driver in realtime mode.
    let c = check(
        &dir,
        &[
            "--driver",
            "sim",
            "--driver-arg=--rt-priority",
            "--driver-arg=20",
            "--timing",
            "report",
        ],
    );
    let names: Vec<String> = c.clauses().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, ALL_CLAUSES, "{}", c.text());
    c.assert_behaviour_passed();
    c.assert_timing_reported(&TIMING_CLAUSES);
    assert_eq!(c.report["timing_judged"], false);
    assert_eq!(c.code(), Some(0), "{}", c.text());
}

#[test]
fn driver_ticking_at_another_rate_fails_rate_and_jitter_only() {
    require_driver();
    let _serial = serial();
    let dir = tmp("sim-rate");
    // The driver runs the scenario at 500 Hz; the checker is told to expect 1 kHz.
    let toml =
        arm_control::config::PAPER_TWO_LINK_TOML.replace("rate_hz = 1000.0", "rate_hz = 500.0");
    assert_ne!(toml, arm_control::config::PAPER_TWO_LINK_TOML);
    let config = dir.join("rate500.toml");
    std::fs::write(&config, toml).unwrap();
    let c = check(
        &dir,
        &[
            "--driver",
            "sim",
            "--config",
            config.to_str().unwrap(),
            "--expect-rate-hz",
            "1000",
            "--only",
            "rate_and_jitter,sequence_gaps",
        ],
    );
    // A 2 ms period never passes for 1 ms, however the host ran the driver (a stall only
    // lengthens periods), and by default (--timing judge) that fails the check.
    assert_fails_only(&c, "rate_and_jitter", "sequence_gaps");
    assert_eq!(c.report["timing_judged"], true);
    assert_eq!(c.report["behaviour_pass"], true);
    // The period the driver keeps: the median, which isolated host stalls do not move (the
    // mean they do: one 24 ms gap in 1000 periods is +1.2 %).
    let values = &c.clause("rate_and_jitter")["values"];
    let median = values["median_period_ns"].as_f64().unwrap();
    assert!(
        (median - 2e6).abs() < 2e4,
        "median period {median} ns, expected 2 ms"
    );
    assert!(
        values["mean_period_ns"].as_f64().unwrap() > 1.9e6,
        "{values}"
    );
}

#[test]
fn driver_stamping_another_contract_version_fails_sample_headers_only() {
    require_driver();
    let _serial = serial();
    let dir = tmp("sim-vnext");
    // A "driver" that is arm-driver-sim with its test hook stamping the next contract version on
    // every sample.
    let script = dir.join("vnext-driver.sh");
    std::fs::write(
        &script,
        format!(
            "#!/bin/sh\nexec '{}' --contract-version-for-test {} \"$@\"\n",
            bin_dir().join("arm-driver-sim").display(),
            shared_types::CONTRACT_VERSION + 1
        ),
    )
    .unwrap();
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    // With the timing clauses only reported, a failed behavioural clause still fails the
    // check.
    let c = check(
        &dir,
        &[
            "--driver",
            script.to_str().unwrap(),
            "--only",
            "sample_headers,sequence_gaps",
            "--timing",
            "report",
        ],
    );
    assert_fails_only(&c, "sample_headers", "sequence_gaps");
    assert_eq!(c.report["behaviour_pass"], false);
}

#[test]
fn missing_driver_is_a_usage_error_with_exit_2() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_arm-check-driver"))
        .args(["--driver", "/nonexistent/arm-driver"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/arm-driver not found"), "{err}");
}
