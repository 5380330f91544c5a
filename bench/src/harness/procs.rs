//! The harness's child processes: starting them with their output in a log, waiting for a
//! group of them with time limits (SIGINT, then SIGKILL), reading back the result files
//! they write, and what their logs and exit statuses say when something went wrong.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use serde::de::DeserializeOwned;

/// Reads the JSON file a process wrote into `T`: `Err` says whether it is missing or does
/// not parse (a renamed or missing field is a parse error, never a silent 0).
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, String> {
    let name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let text = std::fs::read_to_string(path).map_err(|e| format!("no {name}: {e}"))?;
    serde_json::from_str(&text).map_err(|e| format!("{name} does not parse: {e}"))
}

/// Starts `exe args`, stdin closed, stdout and stderr into `log`.
pub fn spawn(exe: &Path, args: &[String], log: &Path) -> Result<Child> {
    let f = std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(f.try_clone()?)
        .stderr(f)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))
}

/// How [`wait_children`] gives up on children.
#[derive(Debug, Clone, Copy)]
pub struct WaitLimits {
    /// SIGINT to all after this long.
    pub timeout: Duration,
    /// SIGINT to the rest this long after the first child (a ring's head) ended.
    pub after_head: Option<Duration>,
    /// SIGKILL (to the children and their children) this long after the SIGINT.
    pub kill_after: Duration,
}

impl WaitLimits {
    /// SIGINT after `timeout`, SIGKILL 30 s later.
    pub fn new(timeout: Duration) -> Self {
        Self {
            timeout,
            after_head: None,
            kill_after: Duration::from_secs(30),
        }
    }
}

/// Waits for all `children`; after `timeout` sends SIGINT, 30 s later SIGKILL. A child that
/// fails makes the others get SIGINT too. Returns whether the timeout hit, and the statuses.
pub fn wait_all(children: Vec<Child>, timeout: Duration) -> Result<(bool, Vec<ExitStatus>)> {
    wait_children(children, WaitLimits::new(timeout))
}

/// [`wait_all`] with other limits. Whether the head-grace or the timeout hit counts as
/// timed out.
pub fn wait_children(
    mut children: Vec<Child>,
    limits: WaitLimits,
) -> Result<(bool, Vec<ExitStatus>)> {
    let t0 = Instant::now();
    let mut status: Vec<Option<ExitStatus>> = vec![None; children.len()];
    let mut signalled: Option<Instant> = None;
    let mut head_done: Option<Instant> = None;
    let mut timed_out = false;
    let mut killed = false;
    loop {
        for (i, c) in children.iter_mut().enumerate() {
            if status[i].is_none() {
                status[i] = c.try_wait()?;
            }
        }
        if status.iter().all(Option::is_some) {
            break;
        }
        if head_done.is_none() && status.first().is_some_and(Option::is_some) {
            head_done = Some(Instant::now());
        }
        let failed = status.iter().flatten().any(|s| !s.success());
        let head_late = limits
            .after_head
            .zip(head_done)
            .is_some_and(|(g, d)| d.elapsed() > g);
        if signalled.is_none() && (failed || head_late || t0.elapsed() > limits.timeout) {
            timed_out = !failed;
            for (i, c) in children.iter().enumerate() {
                if status[i].is_none() {
                    let _ = kill(Pid::from_raw(c.id() as i32), Signal::SIGINT);
                }
            }
            signalled = Some(Instant::now());
        }
        if !killed && signalled.is_some_and(|s| s.elapsed() > limits.kill_after) {
            for (i, c) in children.iter_mut().enumerate() {
                if status[i].is_none() {
                    // A wrapper (strace) would leave its tracee running: kill that first.
                    for d in descendants(c.id()) {
                        let _ = kill(Pid::from_raw(d as i32), Signal::SIGKILL);
                    }
                    let _ = c.kill();
                }
            }
            killed = true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok((timed_out, status.into_iter().flatten().collect()))
}

/// The processes `pid` started that still run (and theirs), from
/// `/proc/<pid>/task/*/children`.
fn descendants(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let mut todo = vec![pid];
    while let Some(p) = todo.pop() {
        let Ok(tasks) = std::fs::read_dir(format!("/proc/{p}/task")) else {
            continue;
        };
        for t in tasks.flatten() {
            let text = std::fs::read_to_string(t.path().join("children")).unwrap_or_default();
            for c in text
                .split_whitespace()
                .filter_map(|c| c.parse::<u32>().ok())
            {
                if !out.contains(&c) {
                    out.push(c);
                    todo.push(c);
                }
            }
        }
    }
    out
}

/// The exit statuses, comma-separated.
pub fn status_text(status: &[ExitStatus]) -> String {
    status
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// The last `lines` lines of a log, colours removed, joined with ` | `.
pub fn log_tail(path: &Path, lines: usize) -> String {
    let text = strip_ansi(&std::fs::read_to_string(path).unwrap_or_default());
    let v: Vec<&str> = text.lines().collect();
    v[v.len().saturating_sub(lines)..].join(" | ")
}

/// The last `<binary>: error:` line of a role's log, without the prefix.
pub fn log_error(path: &Path) -> Option<String> {
    let text = strip_ansi(&std::fs::read_to_string(path).ok()?);
    text.lines()
        .rev()
        .find_map(|l| l.split_once(": error: ").map(|(_, e)| e.trim().to_owned()))
}

/// `text` without the terminal colour sequences (`ESC [ … m`) of the roles' tracing output.
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' && chars.peek() == Some(&'[') {
            for d in chars.by_ref() {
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

/// Removes the CSV logs below `dir` (kept folders keep the small files only).
pub fn remove_csvs(dir: &Path) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            remove_csvs(&p);
        } else if p.extension().is_some_and(|x| x == "csv") {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// `<out>.tmp`: the report so far while the benchmark runs.
pub fn tmp_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".tmp");
    PathBuf::from(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logs_lose_their_colours_and_result_files_say_why_they_are_unusable() {
        assert_eq!(
            strip_ansi("\u{1b}[2mtime\u{1b}[0m \u{1b}[32m INFO\u{1b}[0m x"),
            "time  INFO x"
        );
        let dir = std::env::temp_dir().join(format!("arm-bench-procs-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let f = dir.join("r.json");
        let missing = read_json::<crate::role::RoleResult>(&f).expect_err("no file yet");
        assert!(missing.starts_with("no r.json"), "{missing}");
        std::fs::write(&f, r#"{"role": "a", "cycles": 3}"#).expect("write");
        let bad = read_json::<crate::role::RoleResult>(&f).expect_err("fields missing");
        assert!(bad.starts_with("r.json does not parse"), "{bad}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
