//! The wake-path floor's own variants (`wake-floor floor-stage`) through three real processes
//! on core 0, a few hundred unpaced cycles each: every cycle must make it around the ring
//! with its payload intact and every stage must end on the head's stop. Counts only, never
//! timing.

use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bench::floor::remove_shm;
use bench::role::RoleResult;
use wake_floor::variants::{inheritable_eventfds, Variant};

const CYCLES: u64 = 300;

fn spawn(exe: &Path, args: &[String], log: &Path) -> Child {
    let f = std::fs::File::create(log).expect("log file");
    Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(f.try_clone().expect("log file"))
        .stderr(f)
        .spawn()
        .expect("spawning wake-floor floor-stage")
}

/// Runs one ring of `v`; returns the three results (a, b, c) or what went wrong.
fn ring(exe: &Path, dir: &Path, domain: &str, v: Variant) -> Result<[RoleResult; 3], String> {
    let id = format!("armfloor-test-{}-{}", std::process::id(), v.name());
    remove_shm(&id);
    // The eventfds must stay open in this process until the stages have inherited them.
    let efds = if v == Variant::Eventfd {
        inheritable_eventfds().map_err(|e| e.to_string())?
    } else {
        Vec::new()
    };
    let fds = efds
        .iter()
        .map(|e| e.as_raw_fd().to_string())
        .collect::<Vec<_>>()
        .join(",");
    let mut children = Vec::new();
    for role in ["b", "c", "a"] {
        let mut args: Vec<String> = [
            "floor-stage",
            "--variant",
            v.name(),
            "--role",
            role,
            "--id",
            &id,
            "--domain",
            domain,
            "--cpu",
            "0",
            "--result",
            &dir.join(format!("{role}.json")).display().to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        if v == Variant::Eventfd {
            args.extend(["--eventfds".into(), fds.clone()]);
        }
        if role == "a" {
            args.extend(
                [
                    "--rate-hz",
                    "0",
                    "--cycles",
                    &CYCLES.to_string(),
                    "--max-s",
                    "20",
                ]
                .map(String::from),
            );
        }
        children.push((role, spawn(exe, &args, &dir.join(format!("{role}.log")))));
    }
    let t0 = Instant::now();
    let mut failed = Vec::new();
    for (role, mut c) in children {
        let status = loop {
            if let Some(s) = c.try_wait().expect("try_wait") {
                break Some(s);
            }
            if t0.elapsed() > Duration::from_secs(30) {
                let _ = c.kill();
                let _ = c.wait();
                break None;
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        match status {
            Some(s) if s.success() => {}
            other => failed.push(format!(
                "{role}: {other:?}: {}",
                std::fs::read_to_string(dir.join(format!("{role}.log"))).unwrap_or_default()
            )),
        }
    }
    drop(efds);
    remove_shm(&id);
    if !failed.is_empty() {
        return Err(failed.join("\n"));
    }
    let read = |role: &str| -> Result<RoleResult, String> {
        let t = std::fs::read_to_string(dir.join(format!("{role}.json")))
            .map_err(|e| format!("{role}.json: {e}"))?;
        serde_json::from_str(&t).map_err(|e| format!("{role}.json: {e}"))
    };
    Ok([read("a")?, read("b")?, read("c")?])
}

#[test]
fn every_floor_stage_variant_completes_every_cycle() {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_wake-floor"));
    let root = arm_testkit::tmp("wake-floor", "floor");
    let domain = format!("bflt{}", std::process::id());
    let mut problems = Vec::new();
    for v in Variant::ALL.into_iter().filter(|v| v.native()) {
        let dir = root.join(v.name());
        std::fs::create_dir_all(&dir).expect("test folder");
        match ring(&exe, &dir, &domain, v) {
            Err(e) => problems.push(format!("{}: {e}", v.name())),
            Ok([a, b, c]) => {
                let rtt = a.loop_ns.map(|s| s.count);
                let ok = a.cycles == CYCLES
                    && rtt == Some(CYCLES)
                    && b.cycles == CYCLES
                    && c.cycles == CYCLES
                    && a.corrupt == 0
                    && a.stop_reason == "all cycles ran"
                    && b.stop_reason == "head finished"
                    && c.stop_reason == "head finished";
                if !ok {
                    problems.push(format!(
                        "{}: a {} cycles ({rtt:?} round trips, {} corrupt, {:?}), b {} ({:?}), c {} ({:?})",
                        v.name(),
                        a.cycles,
                        a.corrupt,
                        a.stop_reason,
                        b.cycles,
                        b.stop_reason,
                        c.cycles,
                        c.stop_reason
                    ));
                }
            }
        }
    }
    // The iceoryx2 domains' management segments are the only thing the rings leave.
    if let Ok(rd) = std::fs::read_dir("/dev/shm") {
        for e in rd.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if n.starts_with(&format!("{domain}.")) || n.starts_with(&format!("{domain}-sem.")) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}
