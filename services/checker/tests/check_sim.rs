//! `arm-check-driver` against the simulated arm (`arm-plant`, debug build): every clause
//! passes, and drivers that break a clause fail exactly that clause.
//!
//! Needs the service binaries next to the checker: `scripts/test.sh` runs
//! `cargo build --workspace --bins` first.

mod common;

use std::os::unix::fs::PermissionsExt as _;

use common::{bin_dir, check, serial, tmp};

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

fn require_plant() {
    assert!(
        bin_dir().join("arm-plant").is_file(),
        "{} missing: run `cargo build --workspace --bins` first (scripts/test.sh does)",
        bin_dir().join("arm-plant").display()
    );
}

#[test]
fn simulated_arm_passes_every_clause() {
    require_plant();
    let _serial = serial();
    let dir = tmp("sim-all");
    // At SCHED_FIFO 20, as the launcher runs the plant in realtime mode: with ordinary
    // scheduling the busy VM starts its ticks up to 0.9 ms late at p99.
    let c = check(
        &dir,
        &[
            "--driver",
            "sim",
            "--driver-arg=--rt-priority",
            "--driver-arg=20",
        ],
    );
    let names: Vec<String> = c.clauses().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, ALL_CLAUSES, "{}", c.text());
    let failed = c.failed();
    assert!(failed.is_empty(), "failed: {failed:?}\n{}", c.text());
    assert_eq!(c.code(), Some(0), "{}", c.text());
    assert_eq!(c.report["all_pass"], true);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn driver_ticking_at_another_rate_fails_rate_and_jitter_only() {
    require_plant();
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
    assert!(!c.passed("rate_and_jitter"), "{}", c.text());
    assert!(c.passed("sequence_gaps"), "{}", c.text());
    assert_eq!(c.code(), Some(1), "{}", c.text());
    let mean = c.report["clauses"][0]["values"]["mean_period_ns"]
        .as_f64()
        .unwrap();
    assert!(
        (mean - 2e6).abs() < 2e4,
        "mean period {mean} ns, expected ~2 ms"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn driver_stamping_another_contract_version_fails_sample_headers_only() {
    require_plant();
    let _serial = serial();
    let dir = tmp("sim-v2");
    // A "driver" that is arm-plant with its test hook stamping contract v2 on every sample.
    let script = dir.join("v2-driver.sh");
    std::fs::write(
        &script,
        format!(
            "#!/bin/sh\nexec '{}' --contract-version-for-test 2 \"$@\"\n",
            bin_dir().join("arm-plant").display()
        ),
    )
    .unwrap();
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    let c = check(
        &dir,
        &[
            "--driver",
            script.to_str().unwrap(),
            "--only",
            "sample_headers,sequence_gaps",
        ],
    );
    assert!(!c.passed("sample_headers"), "{}", c.text());
    assert!(c.passed("sequence_gaps"), "{}", c.text());
    assert_eq!(c.code(), Some(1), "{}", c.text());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_driver_is_a_usage_error_with_exit_2() {
    let dir = tmp("missing");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_arm-check-driver"))
        .args(["--driver", "/nonexistent/arm-driver"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/arm-driver not found"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
