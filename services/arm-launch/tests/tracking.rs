//! Motion through the three processes over real iceoryx2: `config/paper_tracking.toml` in
//! lockstep gives the in-process `run.csv` byte for byte and the same bytes twice, meets the
//! paper's 0.02 rad while moving with the NDO (and reports the figure without it), and does
//! so in realtime too; the three-link scenario meets its tolerances.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use arm_report::summary::{read_summary, Summary};

mod common;
use common::{bin_dir, launcher_in, serial, tmp};

fn config(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name)
}

fn launch(cfg: &Path, out: &Path, extra: &[&str]) {
    let o = launcher_in(&bin_dir(), cfg, out, extra)
        .args(["--no-plots", "--no-record"])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "arm-launch {extra:?}: {}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
}

fn tracking_max(run: &Path) -> (Summary, Vec<f64>) {
    let s = read_summary(&run.join("summary.json")).unwrap();
    let t = s
        .tracking
        .clone()
        .expect("a run with [motion] reports its tracking");
    let max = t.tracking_max_rad.clone();
    (s, max)
}

#[test]
fn a_lockstep_tracking_run_is_the_in_process_run_byte_for_byte_and_meets_0_02_rad() {
    let _one = serial();
    let d = tmp("tracking_lockstep");
    let cfg = config("paper_tracking.toml");
    let (a, b, p) = (d.join("a"), d.join("b"), d.join("in"));
    launch(&cfg, &a, &["--mode", "lockstep", "--domain", "sys_trk_a"]);
    launch(
        &cfg,
        &b,
        &["--mode", "lockstep", "--domain", "sys_trk_b", "--ndo", "on"],
    );
    launch(&cfg, &p, &["--in-process"]);
    for setting in ["ndo_on", "ndo_off"] {
        let csv = std::fs::read(a.join(setting).join("run.csv")).unwrap();
        assert!(
            csv.starts_with(b"t,")
                && std::str::from_utf8(&csv[..4000])
                    .unwrap()
                    .contains(",qd1,qd2\n")
        );
        assert!(
            csv == std::fs::read(p.join(setting).join("run.csv")).unwrap(),
            "{setting}: three processes and in-process differ"
        );
    }
    assert!(
        std::fs::read(a.join("ndo_on/run.csv")).unwrap()
            == std::fs::read(b.join("ndo_on/run.csv")).unwrap(),
        "two lockstep runs differ"
    );
    let (s, on) = tracking_max(&a.join("ndo_on"));
    assert!(on.iter().all(|&e| e < 0.02), "NDO on: {on:?}");
    let goal = &s.tracking.as_ref().unwrap().goals[0];
    assert_eq!(goal.result, "succeeded", "{}", goal.detail);
    assert!(goal.slowdown > 1.0);
    // Without the NDO the same figure, reported for comparison: the disturbances win.
    let (_, off) = tracking_max(&a.join("ndo_off"));
    assert!(off.iter().all(|&e| e > 0.1), "NDO off: {off:?}");
}

#[test]
fn a_realtime_tracking_run_meets_0_02_rad() {
    let _one = serial();
    let d = tmp("tracking_realtime");
    let out = d.join("rt");
    launch(
        &config("paper_tracking.toml"),
        &out,
        &["--domain", "sys_trk_rt", "--ndo", "on", "--no-preflight"],
    );
    let (s, on) = tracking_max(&out.join("ndo_on"));
    assert!(s.completed, "{:?}", s.warnings);
    assert!(on.iter().all(|&e| e < 0.02), "realtime, NDO on: {on:?}");
}

#[test]
fn three_links_track_within_their_tolerances_through_the_processes() {
    let _one = serial();
    let d = tmp("tracking_three");
    let out = d.join("three");
    launch(
        &config("three_link_tracking.toml"),
        &out,
        &["--mode", "lockstep", "--domain", "sys_trk_3", "--ndo", "on"],
    );
    let (s, on) = tracking_max(&out.join("ndo_on"));
    assert_eq!(on.len(), 3);
    assert!(on.iter().all(|&e| e < 0.02), "{on:?}");
    let t = s.tracking.unwrap();
    assert!(
        t.goals.iter().all(|g| g.result == "succeeded"),
        "{:?}",
        t.goals
    );
}

/// `config/paper_tracking.toml` with its goals replaced by `goals` (TOML) and `duration_s`.
fn tracking_with(dir: &Path, duration_s: f64, goals: &str) -> PathBuf {
    let text = std::fs::read_to_string(config("paper_tracking.toml")).unwrap();
    let head = &text[..text.find("[[motion.goal]]").unwrap()];
    let head = head.replace("duration_s = 40.0", &format!("duration_s = {duration_s}"));
    let p = dir.join("scenario.toml");
    std::fs::write(&p, format!("{head}{goals}")).unwrap();
    p
}

/// Column `name` of a `run.csv`.
fn column(csv: &str, name: &str) -> Vec<f64> {
    let mut lines = csv.lines();
    let i = lines
        .next()
        .unwrap()
        .split(',')
        .position(|h| h == name)
        .unwrap();
    lines
        .map(|l| l.split(',').nth(i).unwrap().parse().unwrap())
        .collect()
}

#[test]
fn a_preempting_goal_and_a_cancel_keep_speed_and_acceleration_continuous_then_hold() {
    let _one = serial();
    let d = tmp("tracking_preempt");
    let cfg = tracking_with(
        &d,
        30.0,
        "[[motion.goal]]\nat_s = 3.0\nwaypoints = [ { q_rad = [0.5, 0.2] } ]\n\
         [[motion.goal]]\nat_s = 6.0\nwaypoints = [ { q_rad = [1.3, 1.2] } ]\n\
         [[motion.goal]]\nat_s = 15.0\ncancel = true\n",
    );
    let out = d.join("out");
    launch(
        &cfg,
        &out,
        &[
            "--mode",
            "lockstep",
            "--domain",
            "sys_trk_pre",
            "--ndo",
            "on",
        ],
    );
    let run = out.join("ndo_on");
    let s = read_summary(&run.join("summary.json")).unwrap();
    let goals = s.tracking.unwrap().goals;
    let results: Vec<&str> = goals.iter().map(|g| g.result.as_str()).collect();
    assert_eq!(
        results,
        ["preempted", "preempted", "succeeded"],
        "{goals:#?}"
    );
    let csv = std::fs::read_to_string(run.join("run.csv")).unwrap();
    let dt = 1e-3;
    for j in ["qd1", "qd2"] {
        let q = column(&csv, j);
        let v: Vec<f64> = q.windows(2).map(|w| (w[1] - w[0]) / dt).collect();
        let a: Vec<f64> = v.windows(2).map(|w| (w[1] - w[0]) / dt).collect();
        // Moving at both splices (a jump there would be of the order of the speed itself).
        for k in [6000usize, 15000] {
            assert!(v[k].abs() > 0.02, "{j} still at cycle {k}: {}", v[k]);
            // From one cycle to the next, speed changes by at most max_acc dt and
            // acceleration by at most max_jerk dt (2 rad/s², 10 rad/s³), at the splices as
            // everywhere.
            for i in k - 3..k + 3 {
                assert!(
                    (v[i + 1] - v[i]).abs() <= 2.0 * dt * 1.05,
                    "{j}: speed steps at {i}"
                );
                assert!(
                    (a[i + 1] - a[i]).abs() <= 10.0 * dt * 1.05,
                    "{j}: acceleration steps at {i}"
                );
            }
        }
        // The cancel ends at rest and holds.
        let end = (goals[2].end_s / dt) as usize + 1;
        assert!(end + 1000 < q.len());
        assert!(
            q[end..].iter().all(|&x| x == q[end]),
            "{j} holds after the cancel"
        );
    }
    // Held under control: the arm stays at the hold within the goal tolerance.
    let (ql, qd) = (column(&csv, "qL1"), column(&csv, "qd1"));
    let tail = ql.len() - 2000..ql.len();
    assert!(tail.clone().all(|k| (ql[k] - qd[k]).abs() < 0.02));
}

#[test]
fn goals_beyond_the_soft_limits_the_speed_bound_or_the_drive_are_refused_before_the_run() {
    let d = tmp("tracking_refused");
    let cases = [
        ("{ q_rad = [0.5, 3.2] }", "soft limits"),
        (
            "{ q_rad = [0.5, 0.2], t_s = 1.0 }",
            "ndo.max_joint_speed_rad_s",
        ),
        ("{ q_rad = [0.5, 0.2], t_s = 4.0 }", "drive torque"),
    ];
    for (i, (waypoint, reason)) in cases.iter().enumerate() {
        let dir = d.join(format!("case{i}"));
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = tracking_with(
            &dir,
            10.0,
            &format!("[[motion.goal]]\nat_s = 3.0\nwaypoints = [ {waypoint} ]\n"),
        );
        let out = dir.join("out");
        let o = launcher_in(
            &bin_dir(),
            &cfg,
            &out,
            &["--mode", "lockstep", "--domain", "sys_trk_ref"],
        )
        .args(["--no-plots", "--no-record"])
        .output()
        .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{waypoint}: {err}");
        assert!(
            err.contains("motion.goal[0]") && err.contains(reason),
            "{waypoint}: {err}"
        );
        assert!(
            !out.join("ndo_on/driver.log").exists(),
            "refused before the run"
        );
    }
}

#[test]
fn a_path_tolerance_abort_holds_the_arm_where_it_was_under_control() {
    let _one = serial();
    let d = tmp("tracking_abort");
    let text = std::fs::read_to_string(config("paper_tracking.toml")).unwrap();
    let head = &text[..text.find("[[motion.goal]]").unwrap()];
    // A tolerance the moving arm exceeds, and a second goal that must then not start.
    let head = head
        .replace("duration_s = 40.0", "duration_s = 20.0")
        .replace("path_tolerance_rad = [0.1]", "path_tolerance_rad = [0.01]");
    let cfg = d.join("scenario.toml");
    std::fs::write(
        &cfg,
        format!(
            "{head}[[motion.goal]]\nat_s = 3.0\nwaypoints = [ {{ q_rad = [0.5, 0.2] }} ]\n\
             [[motion.goal]]\nat_s = 14.0\nwaypoints = [ {{ q_rad = [1.0, 1.0] }} ]\n"
        ),
    )
    .unwrap();
    let out = d.join("out");
    launch(
        &cfg,
        &out,
        &[
            "--mode",
            "lockstep",
            "--domain",
            "sys_trk_abort",
            "--ndo",
            "on",
        ],
    );
    let run = out.join("ndo_on");
    let s = read_summary(&run.join("summary.json")).unwrap();
    let t = s.tracking.unwrap();
    let a = t.aborted.clone().expect("the motion aborted");
    assert!(
        a.error_rad > 0.01 && a.t_s >= 3.0 && a.t_s < t.goals[0].end_s,
        "{a:?}"
    );
    let results: Vec<&str> = t.goals.iter().map(|g| g.result.as_str()).collect();
    assert_eq!(results, ["aborted", "not_started"], "{:#?}", t.goals);
    assert!(
        t.goals[0].detail.contains(&format!("joint {}", a.joint)),
        "{}",
        t.goals[0].detail
    );
    // From the abort's cycle on the reference is where the arm was measured then, held.
    let csv = std::fs::read_to_string(run.join("run.csv")).unwrap();
    let k = (a.t_s * 1000.0).round() as usize;
    for j in 0..2 {
        let (ql, qd) = (
            column(&csv, &format!("qL{}", j + 1)),
            column(&csv, &format!("qd{}", j + 1)),
        );
        assert_eq!(qd[k], ql[k], "held at the measured angle");
        assert!(qd[k..].iter().all(|&x| x == qd[k]));
        assert!(qd[k - 1] != qd[k], "moving before");
        // Held under control, not let go: within 0.02 rad over the last 3 s, with torque.
        let tail = ql.len() - 3000..ql.len();
        assert!(
            tail.clone().all(|i| (ql[i] - qd[i]).abs() < 0.02),
            "joint {j} holds"
        );
    }
    // The NDO compensating link 1's constant 10 N m (plus its sines): torque on, not zero.
    let u1 = column(&csv, "u1");
    let mean = u1[u1.len() - 3000..].iter().sum::<f64>() / 3000.0;
    assert!(mean < -5.0, "mean torque on joint 1 while holding: {mean}");
}
