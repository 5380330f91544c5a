//! Helpers shared by the checker's integration tests: run `arm-check-driver` and read its
//! JSON report.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub use arm_testkit::serial;

/// Where cargo put `arm-check-driver` and, after `cargo build --workspace --bins`, the
/// drivers (`arm-driver-sim`, `arm-driver-udp`, `arm-robot-emu`).
pub fn bin_dir() -> PathBuf {
    arm_testkit::bin_dir(env!("CARGO_BIN_EXE_arm-check-driver"), &[])
}

/// A fresh directory for one test.
pub fn tmp(name: &str) -> arm_testkit::TmpDir {
    arm_testkit::tmp("arm-check-driver-test", name)
}

/// The result of one `arm-check-driver` run.
pub struct Check {
    pub output: Output,
    pub report: serde_json::Value,
}

impl Check {
    pub fn code(&self) -> Option<i32> {
        self.output.status.code()
    }

    /// Names of the clauses that failed.
    pub fn failed(&self) -> Vec<String> {
        self.clauses()
            .into_iter()
            .filter(|(_, pass)| !pass)
            .map(|(n, _)| n)
            .collect()
    }

    /// `(name, pass)` of every clause in the report.
    pub fn clauses(&self) -> Vec<(String, bool)> {
        self.report["clauses"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| {
                (
                    c["name"].as_str().unwrap().to_owned(),
                    c["pass"].as_bool().unwrap(),
                )
            })
            .collect()
    }

    /// The report's entry of `clause`.
    pub fn clause(&self, clause: &str) -> &serde_json::Value {
        self.report["clauses"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == clause)
            .unwrap_or_else(|| panic!("no clause {clause} in the report:\n{}", self.text()))
    }

    /// Names of the timing clauses in the report (the report marks them).
    pub fn timing_clauses(&self) -> Vec<String> {
        self.report["clauses"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c["timing"] == true)
            .map(|c| c["name"].as_str().unwrap().to_owned())
            .collect()
    }

    /// Every behavioural clause (all but the timing clauses) passed.
    pub fn assert_behaviour_passed(&self) {
        let failed: Vec<String> = self
            .failed()
            .into_iter()
            .filter(|n| self.clause(n)["timing"] != true)
            .collect();
        assert!(
            failed.is_empty(),
            "behavioural clauses failed: {failed:?}\n{}",
            self.text()
        );
        assert_eq!(self.report["behaviour_pass"], true, "{}", self.text());
    }

    /// The timing clauses `names` were evaluated and reported with their measured figures
    /// (whether they passed is the host's as much as the driver's: not asserted), and the
    /// host's steal during their sessions is in the report for a person to judge them by.
    pub fn assert_timing_reported(&self, names: &[&str]) {
        assert_eq!(self.timing_clauses(), names, "{}", self.text());
        for name in names {
            let c = self.clause(name);
            assert!(c["pass"].is_boolean(), "{c}");
            assert!(
                c["measured"].as_str().is_some_and(|m| m.contains("mean")),
                "{name} reports no measured period: {c}"
            );
            for key in [
                "mean_period_ns",
                "median_period_ns",
                "p99_jitter_ns",
                "max_jitter_ns",
                "expected_period_ns",
            ] {
                let v = c["values"][key].as_f64();
                assert!(
                    v.is_some_and(|v| v.is_finite() && v > 0.0),
                    "{name}.{key}: {c}"
                );
            }
            assert!(
                c["values"]["periods"].as_f64().is_some_and(|n| n >= 50.0),
                "{name} measured too few periods: {c}"
            );
            for session in c["sessions"].as_array().unwrap() {
                let s = self.report["sessions"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|s| &s["name"] == session)
                    .unwrap_or_else(|| panic!("no session {session}: {}", self.report));
                assert!(s.get("host_steal_ms").is_some(), "{s}");
            }
            eprintln!(
                "{name} ({}): {}",
                if c["pass"] == true { "PASS" } else { "FAIL" },
                c["measured"].as_str().unwrap()
            );
        }
        let out = String::from_utf8_lossy(&self.output.stdout);
        assert!(
            out.contains(&format!("Timing clauses ({})", names.join(", "))),
            "{out}"
        );
    }

    pub fn passed(&self, clause: &str) -> bool {
        self.clauses()
            .iter()
            .find(|(n, _)| n == clause)
            .unwrap_or_else(|| panic!("no clause {clause} in the report:\n{}", self.text()))
            .1
    }

    /// stdout + stderr, for assertion messages.
    pub fn text(&self) -> String {
        format!(
            "{}\n{}",
            String::from_utf8_lossy(&self.output.stdout),
            String::from_utf8_lossy(&self.output.stderr)
        )
    }
}

/// Runs `arm-check-driver --bin-dir <bin_dir> --json <dir>/report.json --work-dir <dir>/work
/// <args>`.
pub fn check(dir: &Path, args: &[&str]) -> Check {
    let json = dir.join("report.json");
    let output = Command::new(env!("CARGO_BIN_EXE_arm-check-driver"))
        .arg("--bin-dir")
        .arg(bin_dir())
        .arg("--json")
        .arg(&json)
        .arg("--work-dir")
        .arg(dir.join("work"))
        .args(args)
        .output()
        .unwrap();
    let text = std::fs::read_to_string(&json).unwrap_or_else(|e| {
        panic!(
            "no report {} ({e}); output:\n{}\n{}",
            json.display(),
            String::from_utf8_lossy(&output.stdout),
            String::from_utf8_lossy(&output.stderr)
        )
    });
    Check {
        output,
        report: serde_json::from_str(&text).unwrap(),
    }
}
