//! `arm-testkit`: what the process tests of the services (`arm-launch`, `arm-udp`,
//! `arm-check-driver`) share: where the built binaries are, one real-time test at a time, fresh
//! temp folders, the paper scenario with edits, waiting on what a process logs (counted
//! rows, a line), and reading the files it writes. A dev-dependency only; each crate keeps
//! its own specifics (its process guards, its report readers) in `tests/common/mod.rs`.
//!
//! Waits poll a file until a condition holds: what the processes log is the signal, the
//! limit only bounds a broken run (it is no timing criterion).
#![allow(clippy::unwrap_used)] // test helpers: a failure is a test failure with its message

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde::de::DeserializeOwned;

/// How often the waits look again.
const POLL: Duration = Duration::from_millis(10);

/// The folder of the binary `next_to` (a test's `env!("CARGO_BIN_EXE_<name>")`), where
/// cargo put the workspace's binaries. Builds those of `bins` that are missing (each is
/// the binary of the package of the same name, e.g. `arm-driver-sim`), once, and asserts that
/// they are there (`scripts/test.sh` builds them all up front).
pub fn bin_dir(next_to: &str, bins: &[&str]) -> PathBuf {
    static BUILD: Mutex<()> = Mutex::new(());
    let dir = Path::new(next_to).parent().unwrap().to_path_buf();
    let missing = |dir: &Path| -> Vec<&str> {
        bins.iter()
            .copied()
            .filter(|b| !dir.join(b).exists())
            .collect()
    };
    let _one_build = BUILD.lock().unwrap_or_else(|e| e.into_inner());
    let absent = missing(&dir);
    if !absent.is_empty() {
        let mut cargo = Command::new(env!("CARGO"));
        cargo.arg("build");
        for b in &absent {
            cargo.args(["-p", b]);
        }
        let st = cargo.status().unwrap();
        assert!(st.success(), "building {absent:?} failed");
    }
    let absent = missing(&dir);
    assert!(
        absent.is_empty(),
        "{absent:?} not built: run `cargo build --workspace --bins` first (scripts/test.sh does)"
    );
    dir
}

/// Tests with real-time runs take turns (one lock per test binary): they must not compete
/// for the 2 cores.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A fresh, empty temp folder `<prefix>-<name>-<pid>`, removed when the returned guard drops.
pub fn tmp(prefix: &str, name: &str) -> TmpDir {
    let d = std::env::temp_dir().join(format!("{prefix}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TmpDir(d)
}

/// A test's temp folder ([`tmp`]). Dropped at the end of a passing test, it removes the
/// folder, so test runs do not fill the disk with run logs; a failing (panicking) test keeps
/// it and says where, since its logs are the evidence. (`tempfile::TempDir` removes it in
/// both cases and picks a random name; the name here says which test it was.)
#[derive(Debug)]
pub struct TmpDir(PathBuf);

impl std::ops::Deref for TmpDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TmpDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for TmpDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for TmpDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("test failed: its files are kept in {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// The paper scenario with the text replacements `replace` applied in order (each must
/// match), written to `dir/scenario.toml`.
pub fn paper_scenario(dir: &Path, replace: &[(&str, &str)]) -> PathBuf {
    let mut text = arm_control::config::PAPER_TWO_LINK_TOML.to_owned();
    for (from, to) in replace {
        assert!(text.contains(from), "{from:?} not in the paper scenario");
        text = text.replace(from, to);
    }
    let p = dir.join("scenario.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Polls until `done()`; whether it held within `limit`.
pub fn poll_until(limit: Duration, mut done: impl FnMut() -> bool) -> bool {
    let t = Instant::now();
    while !done() {
        if t.elapsed() >= limit {
            return false;
        }
        std::thread::sleep(POLL);
    }
    true
}

/// Polls until `done()`; panics with `why()` if it does not hold within `limit`.
pub fn wait_until(limit: Duration, done: impl FnMut() -> bool, why: impl FnOnce() -> String) {
    if !poll_until(limit, done) {
        panic!("not within {limit:?}: {}", why());
    }
}

/// Data rows of the CSV log `path` so far (0 if it does not exist yet).
pub fn rows(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .map(|s| s.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

/// Waits until the CSV log `path` has at least `n` data rows; panics with `diag()` after
/// `limit`.
pub fn wait_rows(path: &Path, n: usize, limit: Duration, diag: impl FnOnce() -> String) {
    wait_until(
        limit,
        || rows(path) >= n,
        || {
            format!(
                "{} has {} < {n} rows\n{}",
                path.display(),
                rows(path),
                diag()
            )
        },
    );
}

/// Waits until the file `path` contains `needle`; panics with its text after `limit`.
pub fn wait_text(path: &Path, needle: &str, limit: Duration) {
    let text = || std::fs::read_to_string(path).unwrap_or_default();
    wait_until(
        limit,
        || text().contains(needle),
        || format!("{} never said {needle:?}:\n{}", path.display(), text()),
    );
}

/// `path` as `T` (a summary file as its `arm_schema` type, a report): panics saying which
/// file did not read or parse.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> T {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{} does not parse: {e}\n{text}", path.display()))
}

/// `path` as untyped JSON (for files without a Rust type, e.g. the emulator's stats).
pub fn json(path: &Path) -> serde_json::Value {
    read_json(path)
}

/// A child process killed (SIGKILL) on drop if still running, so a failed test leaves none.
pub struct Kid {
    /// What it is called in failure messages.
    pub name: String,
    /// The process.
    pub child: Child,
}

impl Kid {
    /// Spawns `exe` with `args`, stdout discarded, stderr into `dir/<log>.err`.
    pub fn spawn(exe: &Path, args: &[&str], dir: &Path, log: &str) -> Self {
        let err = std::fs::File::create(dir.join(format!("{log}.err"))).unwrap();
        let child = Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::from(err))
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {}: {e}", exe.display()));
        let name = exe
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        Self { name, child }
    }

    /// Waits at most `limit` for the exit.
    pub fn wait_for(&mut self, limit: Duration) -> ExitStatus {
        let mut status = None;
        wait_until(
            limit,
            || {
                status = self.child.try_wait().unwrap();
                status.is_some()
            },
            || format!("{} did not exit", self.name),
        );
        status.unwrap()
    }

    /// Sends `sig` (e.g. "TERM", "KILL").
    pub fn signal(&self, sig: &str) {
        let st = Command::new("kill")
            .args([&format!("-{sig}"), &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
    }
}

impl Drop for Kid {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Starts the robot emulator `exe --bind 127.0.0.1:0 ARGS` (stderr into `dir/emu.err`) and
/// reads the address from its `listening ADDR` line.
pub fn spawn_emulator(exe: &Path, args: &[&str], dir: &Path) -> (Kid, std::net::SocketAddr) {
    let err = std::fs::File::create(dir.join("emu.err")).unwrap();
    let mut child = Command::new(exe)
        .args(["--bind", "127.0.0.1:0"])
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::from(err))
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let kid = Kid {
        name: "arm-robot-emu".to_owned(),
        child,
    };
    let addr = line
        .strip_prefix("listening ")
        .unwrap_or_else(|| {
            let err = std::fs::read_to_string(dir.join("emu.err")).unwrap_or_default();
            panic!("first stdout line {line:?}, stderr: {err}")
        })
        .trim()
        .parse()
        .unwrap();
    (kid, addr)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_temp_folder_is_removed_after_a_passing_test_and_kept_after_a_failing_one() {
        let d = tmp("arm-testkit", "drop");
        let path = d.to_path_buf();
        std::fs::write(d.join("f"), "x").unwrap();
        drop(d);
        assert!(!path.exists());

        let failing = std::thread::spawn(|| {
            let d = tmp("arm-testkit", "panic");
            std::fs::write(d.join("f"), "x").unwrap();
            panic!("a failing test");
        });
        assert!(failing.join().is_err());
        let kept = std::env::temp_dir().join(format!("arm-testkit-panic-{}", std::process::id()));
        assert!(kept.join("f").exists());
        std::fs::remove_dir_all(kept).unwrap();
    }

    #[test]
    fn scenario_edits_waits_and_json() {
        let d = tmp("arm-testkit", "self");
        let p = paper_scenario(&d, &[("duration_s = 20.0", "duration_s = 1")]);
        let s = arm_control::config::Scenario::from_file(&p).unwrap();
        assert_eq!(s.timing.duration_s, 1.0);
        let bad = std::panic::catch_unwind(|| paper_scenario(&d, &[("no such line", "")]));
        assert!(bad.is_err());

        let log = d.join("x.csv");
        assert_eq!(rows(&log), 0);
        std::fs::write(&log, "a,b\n1,2\n3,4\n").unwrap();
        assert_eq!(rows(&log), 2);
        wait_rows(&log, 2, Duration::from_secs(1), String::new);
        let short = std::panic::catch_unwind(|| {
            wait_rows(&log, 3, Duration::from_millis(30), || "diag".into())
        });
        let msg = *short.unwrap_err().downcast::<String>().unwrap();
        assert!(
            msg.contains("has 2 < 3 rows") && msg.contains("diag"),
            "{msg}"
        );
        wait_text(&log, "3,4", Duration::from_secs(1));

        std::fs::write(d.join("v.json"), "{\"n\": 3}").unwrap();
        assert_eq!(json(&d.join("v.json"))["n"], 3);
        #[derive(serde::Deserialize)]
        struct V {
            n: u64,
        }
        assert_eq!(read_json::<V>(&d.join("v.json")).n, 3);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
