//! Live goals through the three processes over real iceoryx2: `arm-move` against a realtime
//! run (a refusal that changes nothing, a move that takes over a running motion, a cancel
//! that preempts it and brakes to a hold, `status`), with every goal event in `summary.json`
//! and on `/arm/motion` in `run.mcap`, and the reference continuous at every splice; and
//! goals in a `--param-script`, which give the same bytes twice in lockstep and are refused
//! before any process starts when they cannot be planned.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use arm_report::summary::read_summary;
use serde_json::Value;

mod common;
use common::{bin_dir, csv_rows, launcher_in, serial, tmp};

/// `config/paper_tracking.toml` with its run cut to `duration_s`, written to `dir`.
fn tracking_config(dir: &Path, duration_s: f64) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper_tracking.toml");
    let text = std::fs::read_to_string(src).unwrap();
    assert!(text.contains("duration_s = 40.0"));
    let cfg = dir.join("tracking.toml");
    std::fs::write(
        &cfg,
        text.replace("duration_s = 40.0", &format!("duration_s = {duration_s}")),
    )
    .unwrap();
    cfg
}

fn arm_move(domain: &str, args: &[&str]) -> Output {
    Command::new(bin_dir().join("arm-move"))
        .args(["--domain", domain])
        .args(args)
        .output()
        .unwrap()
}

fn said(o: &Output) -> String {
    format!(
        "status {}\nstdout: {}\nstderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The number after `started at cycle ` in `arm-move`'s answer.
fn started_at(o: &Output) -> u64 {
    let out = String::from_utf8_lossy(&o.stdout);
    out.split("started at cycle ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .unwrap_or_else(|| panic!("{}", said(o)))
        .parse()
        .unwrap()
}

/// A launcher run, killed on drop if the test fails before it ended.
struct Launched(std::process::Child);

impl Drop for Launched {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// Every message of `/arm/motion` in `run.mcap`.
fn motion_messages(mcap_path: &Path) -> Vec<Value> {
    let bytes = std::fs::read(mcap_path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/arm/motion")
        .map(|m| serde_json::from_slice::<Value>(&m.data).unwrap())
        .collect()
}

/// The largest step of `qd<j>` between two rows of `run.csv`.
fn largest_reference_step(rows: &[std::collections::HashMap<String, f64>], j: usize) -> f64 {
    let key = format!("qd{j}");
    rows.windows(2)
        .map(|w| (w[1][&key] - w[0][&key]).abs())
        .fold(0.0, f64::max)
}

#[test]
fn arm_move_refuses_moves_cancels_and_every_event_is_recorded() {
    let _one = serial();
    let dir = tmp("live-goals-rt");
    let cfg = tracking_config(&dir, 14.0);
    let out = dir.join("out");
    let domain = "sys_live_goals";
    let mut run = Launched(
        launcher_in(&bin_dir(), &cfg, &out, &["--domain", domain])
            .args(["--ndo", "on", "--no-plots", "--no-preflight"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // The loop runs once both stages answer.
    let t0 = Instant::now();
    loop {
        let o = arm_move(domain, &["--timeout-s", "1", "status"]);
        if o.status.success() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{}", said(&o));
        std::thread::sleep(Duration::from_millis(100));
    }
    // Outside the soft limits: refused with the reason, exit code 2, nothing changes.
    let o = arm_move(domain, &["to", "3.5,0"]);
    assert_eq!(o.status.code(), Some(2), "{}", said(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("outside the soft limits [-3, 3]"),
        "{}",
        said(&o)
    );
    // A non-finite angle: refused by the stages' own check, nothing changes.
    let o = arm_move(domain, &["to", "nan,0"]);
    assert_eq!(o.status.code(), Some(2), "{}", said(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("needs 2 finite angles"),
        "{}",
        said(&o)
    );
    // A move, then a cancel while it runs.
    let o = arm_move(domain, &["to", "1.0,1.2"]);
    assert!(o.status.success(), "{}", said(&o));
    let moved = started_at(&o);
    std::thread::sleep(Duration::from_millis(800));
    let o = arm_move(domain, &["cancel"]);
    assert!(o.status.success(), "{}", said(&o));
    let cancelled = started_at(&o);
    assert!(cancelled > moved + 500, "{moved} {cancelled}");
    let o = arm_move(domain, &["status"]);
    let status = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{}", said(&o));
    assert!(status.contains("motion.goal = cancel"), "{status}");
    assert!(status.contains("(live)"), "{status}");
    assert!(status.contains("goal 1 preempted by goal 2"), "{status}");
    let code = run.0.wait().unwrap();
    assert!(code.success(), "arm-launch: {code}");
    let run_dir = out.join("ndo_on");
    let s = read_summary(&run_dir.join("summary.json")).unwrap();
    let t = s.tracking.clone().unwrap();
    let live: Vec<_> = t.goals.iter().filter(|g| g.live).collect();
    assert_eq!(live.len(), 2, "{:?}", t.goals);
    assert_eq!(live[0].result, "preempted", "{}", live[0].detail);
    assert!(live[1].cancel);
    assert_eq!(live[1].result, "succeeded", "{}", live[1].detail);
    let at = |event: &str, goal: Option<usize>| {
        t.events
            .iter()
            .filter(|e| e.event == event && (goal.is_none() || e.goal == goal))
            .map(|e| e.cycle)
            .collect::<Vec<_>>()
    };
    let (g1, g2) = (Some(live[0].index), Some(live[1].index));
    assert_eq!(at("accepted", None), [Some(moved), Some(cancelled)]);
    assert_eq!(at("started", g1), [Some(moved)]);
    assert_eq!(at("preempted", g1), [Some(cancelled)]);
    assert_eq!(at("started", g2), [Some(cancelled)]);
    assert_eq!(at("succeeded", g2).len(), 1);
    let refused: Vec<_> = t.events.iter().filter(|e| e.event == "refused").collect();
    assert_eq!(refused.len(), 2);
    assert!(
        refused[0].detail.starts_with("3.5,0: joint 0"),
        "{refused:?}"
    );
    assert!(refused[1].detail.starts_with("NaN,0: "), "{refused:?}");
    // The same events went to run.mcap as they happened.
    let kinds: Vec<String> = motion_messages(&run_dir.join("run.mcap"))
        .iter()
        .map(|m| m["kind"].as_str().unwrap().to_owned())
        .collect();
    for k in ["accepted", "refused", "started", "preempted", "succeeded"] {
        assert!(kinds.iter().any(|x| x == k), "{k} missing from {kinds:?}");
    }
    // The recording has the reference, equal to run.csv's.
    let bytes = std::fs::read(run_dir.join("run.mcap")).unwrap();
    let recorded: std::collections::HashMap<u64, Vec<f64>> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/arm/command")
        .map(|m| {
            let j: Value = serde_json::from_slice(&m.data).unwrap();
            let q = j["reference_rad"].as_array().unwrap();
            (
                j["seq"].as_u64().unwrap(),
                q.iter().map(|v| v.as_f64().unwrap()).collect(),
            )
        })
        .collect();
    // The reference never jumps: no step between cycles beyond what the speed limit moves
    // it in one, at the splices too.
    let rows = csv_rows(&run_dir.join("run.csv"));
    for j in 1..=2 {
        let step = largest_reference_step(&rows, j);
        assert!(
            step <= 1.0e-3 * 1.001,
            "qd{j} stepped {step} rad in one cycle"
        );
    }
    let row = |k: u64| {
        rows.iter()
            .find(|r| r["t"] >= k as f64 * 1e-3 - 1e-9)
            .unwrap()
    };
    for k in [moved, cancelled, cancelled + 700] {
        let r = row(k);
        let seq = (r["t"] * 1e3).round() as u64;
        assert_eq!(recorded[&seq], [r["qd1"], r["qd2"]], "cycle {seq}");
    }
    // Held at rest at the cancel's end, short of the move's goal.
    let last = rows.last().unwrap();
    let (qd1, qd2) = (last["qd1"], last["qd2"]);
    assert!((qd1 - 1.0).abs() > 1e-3 && (qd2 - 1.2).abs() > 1e-3);
    assert!(
        (row(cancelled)["qd1"] - qd1).abs() > 1e-3,
        "it moved after the cancel"
    );
}

/// A lockstep launch with `--param-script`.
fn scripted(cfg: &Path, out: &Path, script: &Path, domain: &str) -> Output {
    launcher_in(&bin_dir(), cfg, out, &["--domain", domain])
        .args([
            "--mode",
            "lockstep",
            "--ndo",
            "on",
            "--no-plots",
            "--no-record",
        ])
        .arg("--param-script")
        .arg(script)
        .output()
        .unwrap()
}

#[test]
fn a_scripted_goal_gives_the_same_bytes_twice_and_an_infeasible_one_is_refused_up_front() {
    let _one = serial();
    let dir = tmp("live-goals-script");
    let cfg = tracking_config(&dir, 12.0);
    let script = dir.join("goals.toml");
    std::fs::write(
        &script,
        "[[change]]\nat_cycle = 5000\nname = \"motion.goal\"\nvalue = \"1.2,1.0;0.8,0.9\"\n",
    )
    .unwrap();
    let (a, b) = (dir.join("a"), dir.join("b"));
    for (out, domain) in [(&a, "sys_goal_script_a"), (&b, "sys_goal_script_b")] {
        let o = scripted(&cfg, out, &script, domain);
        assert!(o.status.success(), "{}", said(&o));
    }
    let csv = std::fs::read(a.join("ndo_on/run.csv")).unwrap();
    assert!(
        csv == std::fs::read(b.join("ndo_on/run.csv")).unwrap(),
        "two lockstep runs with the same scripted goal differ"
    );
    let s = read_summary(&a.join("ndo_on/summary.json")).unwrap();
    let t = s.tracking.unwrap();
    let g = t.goals.iter().find(|g| g.live).unwrap();
    assert!((g.start_s - 5.0).abs() < 1e-9, "{g:?}");
    assert_eq!(g.goal_rad, [0.8, 0.9]);
    assert!(
        t.events
            .iter()
            .any(|e| e.event == "started" && e.goal == Some(g.index) && e.cycle == Some(5000)),
        "{:?}",
        t.events
    );
    // The goal was swapped in and its events sent on the loops without an allocation of
    // theirs (iceoryx2's measured per-loan allocations aside; a few dozen once at start).
    for role in ["estimator", "controller"] {
        let text = std::fs::read_to_string(a.join(format!("ndo_on/{role}_summary.json"))).unwrap();
        let st: arm_schema::StageSummary = serde_json::from_str(&text).unwrap();
        let c = &st.process;
        let own = c.loop_thread_allocs as i64 - c.allocs_in_iceoryx2_loan as i64;
        assert!(c.alloc_counting && (0..150).contains(&own), "{role}: {c:?}");
        assert!(c.own_allocs_per_cycle < 0.05, "{role}: {c:?}");
        if role == "estimator" {
            assert_eq!(
                st.counters.get("motion_events_lost"),
                Some(&0),
                "{:?}",
                st.counters
            );
        }
    }
    // Outside the soft limits: refused before any process, with the change and the reason.
    std::fs::write(
        &script,
        "[[change]]\nat_cycle = 5000\nname = \"motion.goal\"\nvalue = [3.5, 0.0]\n",
    )
    .unwrap();
    let o = scripted(&cfg, &dir.join("c"), &script, "sys_goal_script_c");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("change 1 (motion.goal = 3.5,0)") && err.contains("soft limits"),
        "{err}"
    );
    assert!(!dir.join("c/ndo_on/run.csv").exists());
}
