//! Helpers shared by the system and fault tests: the service binaries, temp folders,
//! scenario files, processes and their logs.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Folder of the service binaries (`scripts/test.sh` builds them before the tests).
pub fn bin_dir() -> PathBuf {
    let launch = PathBuf::from(env!("CARGO_BIN_EXE_arm-launch"));
    let dir = launch.parent().unwrap().to_path_buf();
    for b in ["arm-plant", "arm-estimator", "arm-controller"] {
        assert!(
            dir.join(b).exists(),
            "{b} not built: run `cargo build --workspace --bins` first (scripts/test.sh does)"
        );
    }
    dir
}

/// Tests with real-time runs take turns: they must not compete for the 2 cores.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A fresh temp folder for test `name`.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("arm-sys-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The paper scenario with `duration_s` and text replacements applied, written to `dir`.
pub fn scenario_with(dir: &Path, duration_s: f64, replace: &[(&str, &str)]) -> PathBuf {
    let mut text = arm_control::config::PAPER_TWO_LINK_TOML
        .replace("duration_s = 20.0", &format!("duration_s = {duration_s}"));
    for (from, to) in replace {
        assert!(text.contains(from), "scenario has no {from:?}");
        text = text.replace(from, to);
    }
    let p = dir.join("scenario.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// One service process with its log file.
pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    /// Starts `bin` with the common arguments (`--config --domain --log-dir`) and `extra`.
    pub fn start(bin: &str, cfg: &Path, domain: &str, dir: &Path, extra: &[&str]) -> Proc {
        let log = dir.join(format!("{bin}.{}.log", std::process::id()));
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .unwrap();
        let child = Command::new(bin_dir().join(bin))
            .args(["--config", cfg.to_str().unwrap(), "--domain", domain])
            .args(["--log-dir", dir.to_str().unwrap()])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(f.try_clone().unwrap())
            .stderr(f)
            .spawn()
            .unwrap();
        Proc {
            name: bin.to_owned(),
            child,
            log,
        }
    }

    pub fn kill9(&mut self) {
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.child.id() as i32),
            nix::sys::signal::Signal::SIGKILL,
        )
        .unwrap();
        let _ = self.child.wait();
    }

    pub fn signal(&self, sig: nix::sys::signal::Signal) {
        nix::sys::signal::kill(nix::unistd::Pid::from_raw(self.child.id() as i32), sig).unwrap();
    }

    /// Waits up to `timeout` for the exit; panics (after killing it) if it does not exit.
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let t = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                return st;
            }
            if t.elapsed() > timeout {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!(
                    "{} did not exit within {timeout:?}:\n{}",
                    self.name,
                    self.log_text()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// Its log without ANSI colours.
    pub fn log_text(&self) -> String {
        strip_ansi(&std::fs::read_to_string(&self.log).unwrap_or_default())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut it = s.chars();
    while let Some(c) = it.next() {
        if c == '\u{1b}' {
            for d in it.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// `dir/name` parsed as JSON.
pub fn json(dir: &Path, name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join(name))
        .unwrap_or_else(|e| panic!("reading {}: {e}", dir.join(name).display()));
    serde_json::from_str(&text).unwrap()
}

/// Rows of a CSV log as maps column → value.
pub fn csv_rows(path: &Path) -> Vec<std::collections::HashMap<String, f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| ((*h).to_owned(), v.parse::<f64>().unwrap_or(f64::NAN)))
                .collect()
        })
        .collect()
}

/// Waits until `path` has at least `rows` data rows (or panics after `timeout`).
pub fn wait_rows(path: &Path, rows: usize, timeout: Duration) {
    let t = Instant::now();
    loop {
        let n = std::fs::read_to_string(path)
            .map(|s| s.lines().count().saturating_sub(1))
            .unwrap_or(0);
        if n >= rows {
            return;
        }
        assert!(
            t.elapsed() < timeout,
            "{} has {n} < {rows} rows",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Waits until `p`'s log contains `needle` (or panics after `timeout`).
pub fn wait_log(p: &Proc, needle: &str, timeout: Duration) {
    let t = Instant::now();
    while !p.log_text().contains(needle) {
        assert!(
            t.elapsed() < timeout,
            "{} never logged {needle:?}:\n{}",
            p.name,
            p.log_text()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}
