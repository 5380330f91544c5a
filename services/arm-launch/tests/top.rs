#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! `arm-top` on a real run: the launcher runs the loop (real processes, real iceoryx2), the
//! monitor attaches in a tmux pane, its screen is read back with `tmux capture-pane`, and
//! `q` detaches it while the run goes on to a clean end.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use arm_report::summary::read_summary;

mod common;
use common::{bin_dir, launcher_in, scenario_with, serial, tmp};

fn tmux(args: &[&str]) -> std::process::Output {
    Command::new("tmux").args(args).output().unwrap()
}

/// Runs `cmd` in a new detached tmux session `session`, `width` x 32.
fn open_pane(session: &str, width: u16, cmd: &str) {
    let width = width.to_string();
    let st = tmux(&[
        "new-session",
        "-d",
        "-s",
        session,
        "-x",
        &width,
        "-y",
        "32",
        cmd,
    ]);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
}

fn pane(session: &str) -> String {
    String::from_utf8_lossy(&tmux(&["capture-pane", "-p", "-t", session]).stdout).into_owned()
}

/// A channel's row of the rates table: the rate and what it is computed from.
#[derive(Debug)]
struct RateRow {
    rate_hz: f64,
    samples: u64,
    absent: u64,
    window_ms: f64,
    /// The seqs the window covers.
    seqs: (u64, u64),
}

/// The rates row of `channel` on the screen, if it shows one with samples.
fn rate_row(screen: &str, channel: &str) -> Option<RateRow> {
    let line = screen
        .lines()
        .find(|l| l.trim_start().starts_with(channel))?;
    let f: Vec<&str> = line.split_whitespace().collect();
    let (a, b) = f.get(5)?.split_once("..=")?;
    Some(RateRow {
        rate_hz: f.get(1)?.parse().ok()?,
        samples: f.get(2)?.parse().ok()?,
        absent: f.get(3)?.parse().ok()?,
        window_ms: f.get(4)?.parse().ok()?,
        seqs: (a.parse().ok()?, b.parse().ok()?),
    })
    .filter(|r| r.samples > 0)
}

/// The rate shown is the count of samples seen over the window measured (to the display's
/// rounding), and that count is what the samples' own sequence numbers say the window
/// covered, less the absent ones. Nothing about how fast the host ran anything.
fn assert_rate_is_what_the_samples_say(channel: &str, r: &RateRow, screen: &str) {
    let from_count = r.samples as f64 / (r.window_ms / 1e3);
    // Rate shown to 1 Hz, window to 0.1 ms.
    let slack = 0.5 + from_count * 0.05 / r.window_ms + 1e-9;
    assert!(
        (r.rate_hz - from_count).abs() <= slack,
        "{channel}: {r:?} shows {} Hz for {from_count} Hz\n{screen}",
        r.rate_hz
    );
    let (a, b) = r.seqs;
    assert!(a <= b, "{channel}: {r:?}\n{screen}");
    assert_eq!(
        r.samples + r.absent,
        b - a + 1,
        "{channel}: samples + absent against the seqs covered {r:?}\n{screen}"
    );
}

const CHANNELS: [&str; 3] = ["arm/sensor", "arm/estimate", "arm/command"];

/// The CPU column of process `name`, if it shows a number.
fn cpu(screen: &str, name: &str) -> Option<f64> {
    screen
        .lines()
        .find(|l| l.trim_start().starts_with(name))
        .and_then(|l| l.split_whitespace().nth(2))
        .and_then(|v| v.parse().ok())
}

#[test]
fn arm_top_shows_the_running_loop_in_a_terminal_and_detaches_on_q() {
    let _turn = serial();
    let dir = tmp("top");
    let cfg = scenario_with(&dir, 8.0, &[]);
    let out = dir.join("out");
    let domain = "sys_top";
    let quick = [
        "--ndo",
        "on",
        "--no-plots",
        "--no-preflight",
        "--domain",
        domain,
    ];
    let mut run = launcher_in(&bin_dir(), &cfg, &out, &quick)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let session = format!("armtop{}", std::process::id());
    let top = bin_dir().join("arm-top");
    let cmd = format!("{} --domain {domain}", top.display());
    open_pane(&session, 100, &cmd);
    // Refreshed once a second; the first windows may start before the loop does, and a
    // process's CPU needs two reads. A screen is read when two captures agree (not in the
    // middle of a redraw).
    let mut screen = String::new();
    let steady = arm_testkit::poll_until(Duration::from_secs(60), || {
        screen = pane(&session);
        std::thread::sleep(Duration::from_millis(100));
        if pane(&session) != screen {
            return false;
        }
        let flowing = CHANNELS.iter().all(|c| rate_row(&screen, c).is_some());
        flowing && cpu(&screen, "arm-estimator").is_some()
    });
    assert!(
        steady,
        "no samples on every channel and CPU on the screen:\n{screen}"
    );
    for c in CHANNELS {
        let r = rate_row(&screen, c).unwrap();
        assert_rate_is_what_the_samples_say(c, &r, &screen);
    }
    // The loop moves on: a later window covers later sensor samples.
    let first = rate_row(&screen, "arm/sensor").unwrap().seqs.1;
    let mut later = String::new();
    let moved = arm_testkit::poll_until(Duration::from_secs(60), || {
        later = pane(&session);
        rate_row(&later, "arm/sensor").is_some_and(|r| r.seqs.0 > first)
    });
    assert!(moved, "no later window after seq {first}:\n{later}");
    let est = cpu(&screen, "arm-estimator").unwrap();
    assert!(est > 0.0 && est < 100.0, "{screen}");
    for want in [
        "driver: running",
        "driver → estimator",
        "sensor → command",
        "deadline misses",
        "arm-estimator",
        "arm-controller",
        "arm-record",
    ] {
        assert!(screen.contains(want), "{want:?} missing in\n{screen}");
    }
    std::fs::write(dir.join("screen.txt"), &screen).unwrap();
    tmux(&["send-keys", "-t", &session, "q"]);
    let gone = arm_testkit::poll_until(Duration::from_secs(10), || {
        !tmux(&["has-session", "-t", &session]).status.success()
    });
    if !gone {
        tmux(&["kill-session", "-t", &session]);
    }
    assert!(gone, "arm-top did not exit on q");
    let st = run.wait().unwrap();
    assert!(st.success(), "the run went on to its end: {st}");
    let s = read_summary(&out.join("ndo_on").join("summary.json")).unwrap();
    assert!(s.safe_stop.is_none() && s.completed, "{:?}", s.safe_stop);
    keep_screen(&dir);
}

#[test]
fn arm_top_shows_the_active_goal_and_its_progress() {
    let _turn = serial();
    let dir = tmp("top-motion");
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper_tracking.toml");
    let cfg = dir.join("tracking.toml");
    let text = std::fs::read_to_string(src).unwrap();
    std::fs::write(&cfg, text.replace("duration_s = 40.0", "duration_s = 9.0")).unwrap();
    let out = dir.join("out");
    let domain = "sys_top_motion";
    let quick = [
        "--ndo",
        "on",
        "--no-plots",
        "--no-preflight",
        "--domain",
        domain,
    ];
    let mut run = launcher_in(&bin_dir(), &cfg, &out, &quick)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let session = format!("armtopm{}", std::process::id());
    let cmd = format!("{} --domain {domain}", bin_dir().join("arm-top").display());
    open_pane(&session, 160, &cmd);
    // The scenario's goal starts at 3 s and runs for longer than the run: running, with a
    // progress that grows.
    let progress = |screen: &str| -> Option<f64> {
        let line = screen
            .lines()
            .find(|l| l.contains("motion: goal 0 running"))?;
        line.split(" · ")
            .nth(1)?
            .split(" %")
            .next()?
            .trim()
            .parse()
            .ok()
    };
    let mut screen = String::new();
    let seen = arm_testkit::poll_until(Duration::from_secs(60), || {
        screen = pane(&session);
        progress(&screen).is_some()
    });
    assert!(seen, "no running goal on the screen:\n{screen}");
    let first = progress(&screen).unwrap();
    let mut later = String::new();
    let grew = arm_testkit::poll_until(Duration::from_secs(30), || {
        later = pane(&session);
        progress(&later).is_some_and(|p| p > first)
    });
    assert!(grew, "the progress stayed at {first} %:\n{later}");
    assert!(
        later.contains("last: cycle 3000: goal 0 started"),
        "{later}"
    );
    tmux(&["kill-session", "-t", &session]);
    assert!(run.wait().unwrap().success());
}

/// `ARM_TOP_SCREEN=<file>` keeps the captured screen (docs/live-tools.md shows one).
fn keep_screen(dir: &Path) {
    if let Ok(to) = std::env::var("ARM_TOP_SCREEN") {
        std::fs::copy(dir.join("screen.txt"), to).unwrap();
    }
}

/// `arm-top --connect` from another network namespace (a second host, through a veth pair)
/// shows the run as the local monitor does: the loop's bridge computes the window on the
/// loop's machine and publishes it on zenoh.
#[test]
fn arm_top_connected_through_the_bridge_shows_the_same_screen_from_another_host() {
    let _turn = serial();
    let dir = tmp("top-connect");
    let cfg = scenario_with(&dir, 8.0, &[]);
    let out = dir.join("out");
    let domain = "sys_top_connect";
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let net = format!("t{}", std::process::id() % 100_000);
    let up = Command::new("bash")
        .arg(root.join("scripts/remote-net.sh"))
        .args(["up", "--name", &net, "--subnet", "13"])
        .output()
        .unwrap();
    assert!(
        up.status.success(),
        "{}",
        String::from_utf8_lossy(&up.stderr)
    );
    let down = || {
        let _ = Command::new("bash")
            .arg(root.join("scripts/remote-net.sh"))
            .args(["down", "--name", &net])
            .status();
    };
    let endpoint = "tcp/10.77.13.1:7447";
    let quick = [
        "--ndo",
        "on",
        "--no-plots",
        "--no-preflight",
        "--domain",
        domain,
        "--bridge",
        "--bridge-arg=--no-foxglove",
    ];
    let listen = format!("--bridge-arg=--listen={endpoint}");
    let mut args = quick.to_vec();
    args.push(&listen);
    let mut run = launcher_in(&bin_dir(), &cfg, &out, &args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let session = format!("armtopc{}", std::process::id());
    let top = bin_dir().join("arm-top");
    let cmd = format!(
        "ip netns exec arm-remote-{net} {} --domain {domain} --connect {endpoint}",
        top.display()
    );
    open_pane(&session, 100, &cmd);
    let mut screen = String::new();
    let steady = arm_testkit::poll_until(Duration::from_secs(60), || {
        screen = pane(&session);
        let flowing = CHANNELS.iter().all(|c| rate_row(&screen, c).is_some());
        flowing && cpu(&screen, "arm-estimator").is_some()
    });
    tmux(&["send-keys", "-t", &session, "q"]);
    let gone = arm_testkit::poll_until(Duration::from_secs(10), || {
        !tmux(&["has-session", "-t", &session]).status.success()
    });
    if !gone {
        tmux(&["kill-session", "-t", &session]);
    }
    let st = run.wait().unwrap();
    down();
    assert!(
        steady,
        "no samples on every channel and CPU on the remote screen:\n{screen}"
    );
    for c in CHANNELS {
        let r = rate_row(&screen, c).unwrap();
        assert_rate_is_what_the_samples_say(c, &r, &screen);
        assert!(
            r.rate_hz > 900.0 && r.rate_hz < 1100.0,
            "{c}: {r:?}\n{screen}"
        );
    }
    let via = format!("via {endpoint}");
    for want in [
        via.as_str(),
        "driver: running",
        "sensor → command",
        "arm-estimator",
        "arm-bridge",
    ] {
        assert!(screen.contains(want), "{want:?} missing in\n{screen}");
    }
    assert!(gone, "arm-top --connect did not exit on q");
    assert!(st.success(), "the run went on to its end: {st}");
}

/// The lines of arm `name` on a screen of several: from the line naming it to the line
/// before the next that names one of `others`.
fn arm_section<'a>(screen: &'a str, name: &str, others: &[&str]) -> Option<String> {
    let lines: Vec<&'a str> = screen.lines().collect();
    let start = lines.iter().position(|l| l.contains(name))?;
    let end = lines[start + 1..]
        .iter()
        .position(|l| others.iter().any(|o| *o != name && l.contains(o)))
        .map_or(lines.len(), |i| start + 1 + i);
    Some(lines[start..end].join("\n"))
}

/// The CPU of process `name` in a panel's `name cpu · name cpu` line, if it shows a number.
fn inline_cpu(section: &str, name: &str) -> Option<f64> {
    let at = section.find(&format!("{name} "))? + name.len();
    section[at..].split_whitespace().next()?.parse().ok()
}

/// `arm-top --launch DIR` on a launch of two arms (`arm-launch --arms 2`), each in its own
/// domain on its own core: one panel per arm, named as `arms.json` names it, each with its
/// own rates.
#[test]
fn arm_top_of_a_launch_shows_every_arm_in_a_panel_of_its_own() {
    let _turn = serial();
    let dir = tmp("top-launch");
    let cfg = scenario_with(&dir, 6.0, &[]);
    // One launch of two arms (`--arms 2`, domain base `topa`): each in its own domain on
    // its own core, listed in the launch's arms.json, which arm-top reads.
    let arms = [("arm0", "topa0"), ("arm1", "topa1")];
    let names = arms.map(|(n, _)| n);
    let launch = dir.join("launch");
    let args = [
        "--arms",
        "2",
        "--domain",
        "topa",
        "--mode",
        "realtime",
        "--ndo",
        "on",
        "--no-plots",
        "--no-record",
        "--no-preflight",
    ];
    let mut run = launcher_in(&bin_dir(), &cfg, &launch, &args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    assert!(
        arm_testkit::poll_until(Duration::from_secs(30), || launch
            .join("arms.json")
            .exists()),
        "no arms.json"
    );
    let session = format!("armtopl{}", std::process::id());
    let top = bin_dir().join("arm-top");
    let cmd = format!("{} --launch {}", top.display(), launch.display());
    open_pane(&session, 100, &cmd);
    // A steady screen (two captures agree) on which both arms' sensors flow through a whole
    // window (not the first, which the loop started during) and the CPU has been read twice.
    let flowing = |screen: &str| {
        names.iter().all(|n| {
            arm_section(screen, n, &names).is_some_and(|s| {
                rate_row(&s, "arm/sensor").is_some_and(|r| r.seqs.0 > 0)
                    && inline_cpu(&s, "arm-estimator").is_some()
            })
        })
    };
    let mut screen = String::new();
    let steady = arm_testkit::poll_until(Duration::from_secs(60), || {
        screen = pane(&session);
        std::thread::sleep(Duration::from_millis(100));
        pane(&session) == screen && flowing(&screen)
    });
    std::fs::write(dir.join("screen.txt"), &screen).unwrap();
    tmux(&["send-keys", "-t", &session, "q"]);
    let gone = arm_testkit::poll_until(Duration::from_secs(10), || {
        !tmux(&["has-session", "-t", &session]).status.success()
    });
    if !gone {
        tmux(&["kill-session", "-t", &session]);
    }
    let done = run.wait().unwrap();
    assert!(steady, "not both arms' sensors on the screen:\n{screen}");
    for (name, domain) in arms {
        let s = arm_section(&screen, name, &names).unwrap();
        let title = s.lines().next().unwrap();
        assert!(title.contains(&format!("domain {domain}")), "{screen}");
        assert!(s.contains("driver: running"), "{name}:\n{screen}");
        for p in ["arm-estimator", "arm-controller", "arm-driver-sim"] {
            let cpu = inline_cpu(&s, p);
            assert!(cpu.is_some_and(|c| c < 100.0), "{name}: {p}\n{screen}");
        }
        let r = rate_row(&s, "arm/sensor").unwrap();
        assert_rate_is_what_the_samples_say(name, &r, &screen);
        assert!(
            r.rate_hz > 900.0 && r.rate_hz < 1100.0,
            "{name}: {r:?}\n{screen}"
        );
    }
    assert!(gone, "arm-top --launch did not exit on q");
    assert!(
        done.success(),
        "both arms' runs went on to their end: {done}"
    );
    if let Ok(to) = std::env::var("ARM_TOP_LAUNCH_SCREEN") {
        std::fs::copy(dir.join("screen.txt"), to).unwrap();
    }
}
