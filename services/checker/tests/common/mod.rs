//! Helpers shared by the checker's integration tests: run `arm-check-driver` and read its
//! JSON report.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, MutexGuard};

/// Where cargo put `arm-check-driver` and, after `cargo build --workspace --bins`, the
/// drivers (`arm-plant`, `arm-driver-udp`, `arm-robot-emu`).
pub fn bin_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_arm-check-driver"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The checks measure real-time behaviour: run them one at a time so that two drivers do
/// not compete for the cores.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A fresh directory for one test.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("arm-checker-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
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

    /// `(name, pass)` of every clause in the report.
    /// Names of the clauses that failed.
    pub fn failed(&self) -> Vec<String> {
        self.clauses()
            .into_iter()
            .filter(|(_, pass)| !pass)
            .map(|(n, _)| n)
            .collect()
    }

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
