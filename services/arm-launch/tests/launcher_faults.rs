#![allow(clippy::unwrap_used)]
//! Faults of the path users run: everything through `arm-launch`, not processes started by
//! hand. A dead or stopped stage is a safe stop of the driver; a killed launcher takes its
//! processes with it; one launch per domain; a run of no cycles is refused; small input
//! errors say what is wrong. Judged by what the run wrote (summary, logs, exit codes) after
//! waiting for conditions (rows in a log, a process gone), never by timing: the waits'
//! limits are hang guards only.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

use arm_report::summary::Summary;
use arm_schema::Fault;
use common::{bin_dir, launcher_in, scenario_with, serial, tmp, wait_rows};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

/// A run long enough that every kill lands in its middle [s].
const LONG_RUN_S: f64 = 600.0;

/// Hang guard of every wait.
const GUARD: Duration = Duration::from_secs(90);

/// One `arm-launch` running in the background, its stdout and stderr in files; killed (with
/// its processes) on drop.
struct Launch {
    child: Child,
    out: PathBuf,
    stderr: PathBuf,
}

impl Launch {
    /// `arm-launch --ndo on --no-plots --no-preflight --no-record --domain <domain>` with
    /// `extra`, into `dir/out<tag>`.
    fn start(cfg: &Path, dir: &Path, tag: &str, domain: &str, extra: &[&str]) -> Self {
        let out = dir.join(format!("out{tag}"));
        let stderr = dir.join(format!("launch{tag}.stderr"));
        let child = launcher_in(&bin_dir(), cfg, &out, &["--ndo", "on", "--no-plots"])
            .args(["--no-preflight", "--no-record", "--domain", domain])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(dir.join(format!("launch{tag}.stdout"))).unwrap())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .unwrap();
        Self { child, out, stderr }
    }

    fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    fn run_dir(&self) -> PathBuf {
        self.out.join("ndo_on")
    }

    /// Waits until the driver has logged `rows` cycles: the run is under way.
    fn wait_running(&self, rows: usize) {
        wait_rows(&self.run_dir().join("driver.csv"), rows, GUARD);
    }

    fn try_wait(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().unwrap()
    }

    /// Waits for the launcher's exit (panics with its stderr after [`GUARD`]).
    fn wait(&mut self) -> ExitStatus {
        let mut st = None;
        arm_testkit::poll_until(GUARD, || {
            st = self.try_wait();
            st.is_some()
        });
        st.unwrap_or_else(|| panic!("arm-launch did not exit:\n{}", self.stderr_text()))
    }

    fn stderr_text(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    fn summary_text(&self) -> String {
        std::fs::read_to_string(self.run_dir().join("summary.json")).unwrap_or_else(|e| {
            panic!(
                "no summary.json ({e}); arm-launch said:\n{}",
                self.stderr_text()
            )
        })
    }

    /// The launcher's children: (pid, executable name).
    fn children(&self) -> Vec<(i32, String)> {
        children_of(self.pid())
    }

    /// The pid of the child running `exe`.
    fn child_pid(&self, exe: &str) -> i32 {
        self.children()
            .into_iter()
            .find(|(_, c)| c == exe)
            .unwrap_or_else(|| panic!("no {exe} among {:?}", self.children()))
            .0
    }
}

impl Drop for Launch {
    fn drop(&mut self) {
        if self.try_wait().is_none() {
            let kids = self.children();
            let _ = self.child.kill();
            let _ = self.child.wait();
            for (pid, _) in kids {
                let _ = kill(Pid::from_raw(pid), Signal::SIGKILL);
            }
        }
    }
}

/// The processes whose parent is `pid`: (pid, command name), from `/proc/*/stat`.
fn children_of(pid: i32) -> Vec<(i32, String)> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else {
            continue;
        };
        let rest: Vec<&str> = stat[close + 1..].split_whitespace().collect();
        if rest.get(1).and_then(|s| s.parse::<i32>().ok()) == Some(pid) {
            v.push((p, stat[open + 1..close].to_owned()));
        }
    }
    v
}

/// Whether `pid` still runs (a zombie does not).
fn alive(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rfind(')')
            .and_then(|i| s[i + 1..].trim_start().chars().next())
            .is_some_and(|c| c != 'Z' && c != 'X')
    })
}

/// How a stage is taken out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Takeout {
    Kill,
    Stop,
}

/// Takes `exe` out in the middle of a launched run and checks that the run ended in the
/// driver's safe state naming `fault`, with the safe stop's exit code, logs that say so,
/// and no process left behind.
fn stage_fault_is_a_safe_stop(exe: &str, how: Takeout, fault: Fault, domain: &str) {
    let _s = serial();
    let d = tmp(&format!("lf-{how:?}-{exe}"));
    let cfg = scenario_with(&d, LONG_RUN_S, &[]);
    let mut l = Launch::start(&cfg, &d, "", domain, &[]);
    l.wait_running(800);
    let victim = l.child_pid(exe);
    let others: Vec<i32> = l.children().into_iter().map(|(p, _)| p).collect();
    let sig = match how {
        Takeout::Kill => Signal::SIGKILL,
        Takeout::Stop => Signal::SIGSTOP,
    };
    kill(Pid::from_raw(victim), sig).unwrap();
    let st = l.wait();
    let err = l.stderr_text();
    assert_eq!(st.code(), Some(3), "exit code of a safe stop:\n{err}");

    let text = l.summary_text();
    assert!(
        !text.contains("\\u001b") && !text.contains('\u{1b}'),
        "colour codes in summary.json:\n{text}"
    );
    let s: Summary = serde_json::from_str(&text).unwrap();
    let stop = s
        .safe_stop
        .clone()
        .unwrap_or_else(|| panic!("no safe stop:\n{text}\n{err}"));
    assert_eq!(stop.fault, fault, "{stop:?}\n{err}");
    assert!(!s.completed, "{text}");
    let what = match how {
        Takeout::Kill => format!("{} failed (signal: 9", exe.trim_start_matches("arm-")),
        Takeout::Stop => format!("(pid {victim}) is stopped"),
    };
    let all_warnings = s.warnings.join("\n");
    for needle in [
        what.as_str(),
        &format!("the driver put the arm in its safe state ({fault})"),
    ] {
        assert!(
            all_warnings.contains(needle),
            "{needle:?} not in {all_warnings}"
        );
        assert!(
            err.contains(needle),
            "{needle:?} not in the launcher's output:\n{err}"
        );
    }
    assert!(
        err.contains(&format!("ended in the safe state ({fault} at cycle")),
        "{err}"
    );
    let driver_log = std::fs::read_to_string(l.run_dir().join("driver.log")).unwrap();
    assert!(driver_log.contains("→ safe state"), "{driver_log}");
    // Nothing is left behind, the stopped stage included.
    for pid in others {
        assert!(!alive(pid), "pid {pid} outlived the launch");
    }
}

#[test]
fn a_killed_controller_under_the_launcher_is_a_safe_stop() {
    stage_fault_is_a_safe_stop(
        "arm-controller",
        Takeout::Kill,
        Fault::ControllerLost,
        "lf_killctl",
    );
}

#[test]
fn a_killed_estimator_under_the_launcher_is_a_safe_stop() {
    stage_fault_is_a_safe_stop(
        "arm-estimator",
        Takeout::Kill,
        Fault::EstimatorLost,
        "lf_killest",
    );
}

#[test]
fn a_stopped_controller_under_the_launcher_is_a_safe_stop() {
    stage_fault_is_a_safe_stop(
        "arm-controller",
        Takeout::Stop,
        Fault::ControllerStopped,
        "lf_stopctl",
    );
}

#[test]
fn a_stopped_estimator_under_the_launcher_is_a_safe_stop() {
    stage_fault_is_a_safe_stop(
        "arm-estimator",
        Takeout::Stop,
        Fault::EstimatorStopped,
        "lf_stopest",
    );
}

#[test]
fn the_processes_of_a_killed_launcher_die_with_it_and_the_domain_runs_again() {
    let _s = serial();
    let d = tmp("lf-killed-launcher");
    let cfg = scenario_with(&d, LONG_RUN_S, &[]);
    let domain = "lf_killlaunch";
    let mut l = Launch::start(&cfg, &d, "1", domain, &[]);
    l.wait_running(500);
    let kids = l.children();
    let names: Vec<&str> = kids.iter().map(|(_, n)| n.as_str()).collect();
    for exe in ["arm-estimator", "arm-controller", "arm-driver-sim"] {
        assert!(names.contains(&exe), "{names:?}");
    }
    kill(Pid::from_raw(l.pid()), Signal::SIGKILL).unwrap();
    l.wait();
    arm_testkit::wait_until(
        GUARD,
        || kids.iter().all(|(p, _)| !alive(*p)),
        || format!("children of the killed launcher still run: {kids:?}"),
    );
    let driver_log = std::fs::read_to_string(l.run_dir().join("driver.log")).unwrap();
    assert!(
        driver_log.contains("interrupted; logs flushed"),
        "{driver_log}"
    );

    let mut next = Launch::start(&cfg, &d, "2", domain, &["--cycles", "300"]);
    let st = next.wait();
    assert!(st.success(), "{st:?}\n{}", next.stderr_text());
    let s: Summary = serde_json::from_str(&next.summary_text()).unwrap();
    assert!(s.completed && s.safe_stop.is_none(), "{s:?}");
}

#[test]
fn two_launches_in_one_domain_at_once_one_runs_the_other_is_refused() {
    let _s = serial();
    let d = tmp("lf-two-launches");
    let cfg = scenario_with(&d, LONG_RUN_S, &[]);
    let domain = "lf_twice";
    let mut a = Launch::start(&cfg, &d, "a", domain, &[]);
    let mut b = Launch::start(&cfg, &d, "b", domain, &[]);
    // Both runs are long: whichever took the domain is still running when the other gives up.
    let mut refused = None;
    arm_testkit::poll_until(GUARD, || {
        refused = match (a.try_wait(), b.try_wait()) {
            (Some(st), None) => Some(("a", st)),
            (None, Some(st)) => Some(("b", st)),
            (Some(x), Some(y)) => panic!(
                "both ended: {x:?} {y:?}\n{}\n{}",
                a.stderr_text(),
                b.stderr_text()
            ),
            (None, None) => None,
        };
        refused.is_some()
    });
    let (which, st) = refused.expect("neither launch was refused");
    let (loser, winner) = if which == "a" {
        (&a, &mut b)
    } else {
        (&b, &mut a)
    };
    let err = loser.stderr_text();
    assert_eq!(st.code(), Some(2), "{err}");
    let want = format!(
        "domain `{domain}` is in use by another arm-launch (pid {})",
        winner.pid()
    );
    assert!(err.contains(&want), "{want:?} not in:\n{err}");
    // The other one runs undisturbed; stopped with Ctrl-C it keeps its logs.
    winner.wait_running(500);
    kill(Pid::from_raw(winner.pid()), Signal::SIGINT).unwrap();
    assert_eq!(winner.wait().code(), Some(130), "{}", winner.stderr_text());
}

/// Runs `arm-launch` with `args` to its end (a hang guard kills it): exit code and stderr.
fn refused(args: &[&str]) -> (Option<i32>, String) {
    let d = tmp("lf-refused");
    let err = d.join("stderr");
    let mut c = Command::new(env!("CARGO_BIN_EXE_arm-launch"))
        .args(["--bin-dir", bin_dir().to_str().unwrap(), "--no-preflight"])
        .args(args)
        .current_dir(&d)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    let mut st = None;
    arm_testkit::poll_until(GUARD, || {
        st = c.try_wait().unwrap();
        st.is_some()
    });
    if st.is_none() {
        let _ = c.kill();
        let _ = c.wait();
        panic!("arm-launch {args:?} hangs");
    }
    (st.unwrap().code(), std::fs::read_to_string(&err).unwrap())
}

#[test]
fn a_run_of_no_cycles_is_refused_up_front() {
    let _s = serial();
    let (code, err) = refused(&["--cycles", "0", "--domain", "lf_zero"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--cycles"), "{err}");
    let d = tmp("lf-zero-duration");
    let cfg = scenario_with(&d, 1e-9, &[]);
    let out = d.join("out");
    let (code, err) = refused(&[
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--domain",
        "lf_zero",
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("timing.duration_s = 0.000000001 is out of range: at least one period"),
        "{err}"
    );
}

#[test]
fn small_input_errors_say_what_is_wrong() {
    let _s = serial();
    // A bad --domain is a usage error.
    let (code, err) = refused(&["--domain", "no spaces", "--in-process"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--domain") && err.contains("ASCII letters"),
        "{err}"
    );

    // An --out that cannot be created is named, with and without a scenario file.
    let (code, err) = refused(&["--out", "/dev/null/sub", "--in-process"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("/dev/null/sub"), "{err}");
    let d = tmp("lf-small");
    let cfg = scenario_with(&d, 1.0, &[]);
    let c = cfg.to_str().unwrap();
    let (code, err) = refused(&["--config", c, "--out", "/dev/null/sub", "--in-process"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("/dev/null/sub"), "{err}");

    // A name too long for the table is refused at validation.
    let long = format!("name = \"{}\"", "n".repeat(70_000));
    let named = scenario_with(&d, 1.0, &[("name = \"paper_two_link\"", &long)]);
    let (code, err) = refused(&["--config", named.to_str().unwrap(), "--in-process"]);
    assert_eq!(code, Some(1), "{}", &err[..err.len().min(500)]);
    assert!(
        err.contains("name is 70000 characters long; at most 256 are allowed"),
        "{}",
        &err[..err.len().min(500)]
    );
    assert!(err.len() < 2_000, "{} bytes", err.len());

    // A 40 MB bad line is not echoed whole.
    let huge = d.join("huge.toml");
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push_str("\nbroken = ");
    text.push_str(&"x".repeat(40_000_000));
    std::fs::write(&huge, text).unwrap();
    let (code, err) = refused(&["--config", huge.to_str().unwrap(), "--in-process"]);
    assert_eq!(code, Some(1), "{}", &err[..err.len().min(500)]);
    assert!(
        err.contains("invalid config"),
        "{}",
        &err[..err.len().min(500)]
    );
    assert!(err.len() < 4_000, "{} bytes echoed", err.len());
}
