//! Helpers of the emulator's process tests: the emulator child, its address, files.
#![allow(clippy::unwrap_used, dead_code)]

use std::path::Path;

pub use arm_testkit::{json, serial, Kid};

/// A fresh directory for one test.
pub fn tmp(name: &str) -> arm_testkit::TmpDir {
    arm_testkit::tmp("arm-robot-emu", name)
}

/// Starts `arm-robot-emu --bind 127.0.0.1:0 ARGS`, reads its `listening ADDR` line.
pub fn spawn_emulator(args: &[&str], dir: &Path) -> (Kid, std::net::SocketAddr) {
    arm_testkit::spawn_emulator(Path::new(env!("CARGO_BIN_EXE_arm-robot-emu")), args, dir)
}

/// `dir/name` as text ("" if missing).
pub fn read(dir: &Path, name: &str) -> String {
    std::fs::read_to_string(dir.join(name)).unwrap_or_default()
}
