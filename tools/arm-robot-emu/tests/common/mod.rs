//! Helpers of the emulator's process tests: the emulator child, its address, files.
#![allow(clippy::unwrap_used, dead_code)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

pub use arm_testkit::{json, serial};

/// A fresh directory for one test.
pub fn tmp(name: &str) -> arm_testkit::TmpDir {
    arm_testkit::tmp("arm-robot-emu", name)
}

/// A child process killed (SIGKILL) on drop if still running, so a failed test leaves none.
pub struct Kid {
    pub name: String,
    pub child: Child,
}

impl Kid {
    /// Waits at most `limit` for the exit.
    pub fn wait_for(&mut self, limit: Duration) -> ExitStatus {
        let mut status = None;
        arm_testkit::wait_until(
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

/// Starts `arm-robot-emu --bind 127.0.0.1:0 ARGS`, reads its `listening ADDR` line.
pub fn spawn_emulator(args: &[&str], dir: &Path) -> (Kid, std::net::SocketAddr) {
    let err = std::fs::File::create(dir.join("emu.err")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_arm-robot-emu"))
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
            panic!(
                "first stdout line {line:?}, stderr: {}",
                read(dir, "emu.err")
            )
        })
        .trim()
        .parse()
        .unwrap();
    (kid, addr)
}

/// `dir/name` as text ("" if missing).
pub fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_default()
}
