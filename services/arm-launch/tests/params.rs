#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! Live parameters in real runs (real processes, real iceoryx2 request-response): `arm-param`
//! against a realtime run, and `--param-script` in lockstep, where the same script must give
//! the same bytes.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use arm_control::tuning::{gain_window, Postures};
use arm_report::summary::read_summary;
use arm_schema::Role;
use serde_json::Value;

mod common;
use common::{bin_dir, launcher_in, lockstep_launcher, scenario_with, serial, stage_summary, tmp};

fn arm_param(domain: &str, args: &[&str]) -> Output {
    Command::new(bin_dir().join("arm-param"))
        .args(["--domain", domain])
        .args(args)
        .output()
        .unwrap()
}

fn out_text(o: &Output) -> String {
    format!(
        "status {}\nstdout: {}\nstderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `param_epoch` of every message of `topic` in `run.mcap`, by seq.
fn epochs(mcap_path: &Path, topic: &str) -> Vec<(u64, u64)> {
    let bytes = std::fs::read(mcap_path).unwrap();
    let mut v: Vec<(u64, u64)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == topic)
        .map(|m| {
            let j: Value = serde_json::from_slice(&m.data).unwrap();
            (
                j["seq"].as_u64().unwrap(),
                j["param_epoch"].as_u64().unwrap(),
            )
        })
        .collect();
    v.sort_unstable();
    v
}

fn events(mcap_path: &Path, kind: &str) -> Vec<Value> {
    let bytes = std::fs::read(mcap_path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/arm/events")
        .map(|m| serde_json::from_slice::<Value>(&m.data).unwrap())
        .filter(|e| e["kind"] == kind)
        .collect()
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

/// The number after `from cycle ` in `arm-param set`'s answer.
fn from_cycle(said: &str) -> u64 {
    said.split("from cycle ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn arm_param_changes_a_realtime_run_at_a_stamped_cycle_and_refuses_below_the_bound() {
    let _turn = serial();
    let dir = tmp("params-rt");
    // Long enough never to end by itself: the test ends it with Ctrl-C (SIGINT) once its
    // calls are done, so no call depends on how much of the run is left.
    let cfg = scenario_with(&dir, 3600.0, &[]);
    let out = dir.join("out");
    let domain = "sys_params_rt";
    let mut run = Launched(
        launcher_in(&bin_dir(), &cfg, &out, &["--domain", domain])
            .args(["--ndo", "on", "--no-plots", "--no-preflight"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Wait until both stages answer with a cycle: the loop runs.
    let t0 = Instant::now();
    let listing = loop {
        let o = arm_param(domain, &["--timeout-s", "1", "get"]);
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        if o.status.success() && text.matches(": at cycle").count() == 2 {
            break text;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{}", out_text(&o));
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        listing.starts_with("ndo.c = 10  (must exceed the tight bound 4.0000"),
        "{listing}"
    );
    assert!(listing.contains("ndo.compensation = on\n"), "{listing}");
    assert!(listing.contains("lqr.setpoint_rad = 0,0\n"), "{listing}");
    assert!(listing.contains("# estimator: at cycle"), "{listing}");
    assert!(listing.contains("parameter epoch 0"), "{listing}");

    // Refused with the config rules' reason; nothing changes.
    let low = arm_param(domain, &["set", "ndo.c", "3"]);
    assert_eq!(low.status.code(), Some(2), "{}", out_text(&low));
    let why = String::from_utf8_lossy(&low.stderr);
    assert!(why.contains("ndo.c = 3 refused"), "{why}");
    assert!(
        why.contains("below the tight stability bound 4.0000"),
        "{why}"
    );
    let links = arm_param(domain, &["set", "lqr.setpoint_rad", "0.2"]);
    assert_eq!(links.status.code(), Some(2), "{}", out_text(&links));
    assert!(
        String::from_utf8_lossy(&links.stderr).contains("has 1 entries but arm.n_links = 2"),
        "{}",
        out_text(&links)
    );
    // Above the sampled loop's window (the design tool's, less the margin): refused, naming it.
    let s = arm_control::config::Scenario::from_file(&cfg).unwrap();
    let d = arm_control::design::Design::new(&s).unwrap();
    let window = gain_window(&s, &d, Postures::Path).live_text();
    for big in ["1e308", "1e20"] {
        // The refusal scans the whole window in both stages (off the loop): seconds, so
        // a generous answer timeout (a hang guard, not a timing assertion).
        let o = arm_param(domain, &["--timeout-s", "60", "set", "ndo.c", big]);
        assert_eq!(o.status.code(), Some(2), "{}", out_text(&o));
        let why = String::from_utf8_lossy(&o.stderr);
        assert!(why.contains(&format!("ndo.c = {big} refused")), "{why}");
        assert!(
            why.contains(&format!("outside the admissible window {window}")),
            "{window}: {why}"
        );
    }
    // The sentinel of "the next cycle" cannot be given.
    let max = arm_param(
        domain,
        &["set", "ndo.c", "20", "--at-cycle", &u64::MAX.to_string()],
    );
    assert_eq!(max.status.code(), Some(2), "{}", out_text(&max));
    let still = arm_param(domain, &["get"]);
    let still = String::from_utf8_lossy(&still.stdout);
    assert!(still.starts_with("ndo.c = 10 "), "{still}");
    assert_eq!(still.matches("parameter epoch 0").count(), 2, "{still}");
    assert!(!still.contains("# pending"), "{still}");

    // Accepted: in effect on both stages from one cycle, which `set` prints.
    let set = arm_param(domain, &["set", "ndo.c", "30"]);
    assert!(set.status.success(), "{}", out_text(&set));
    let said = String::from_utf8_lossy(&set.stdout).into_owned();
    assert!(
        said.starts_with("ndo.c = 30 (was 10): in effect from cycle "),
        "{said}"
    );
    let cycle = from_cycle(&said);
    assert!(said.contains("(epoch 1)"), "{said}");

    // A change for a far cycle waits; a plain change after it still takes effect now, and
    // `get` tells the values in force from the one pending.
    let far = arm_param(
        domain,
        &["set", "ndo.compensation", "off", "--at-cycle", "99999999"],
    );
    assert!(far.status.success(), "{}", out_text(&far));
    let said_far = String::from_utf8_lossy(&far.stdout).into_owned();
    assert!(
        said_far.contains("scheduled (epoch 2) for cycle 99999999"),
        "{said_far}"
    );
    // Prepared on the values in force, the waiting change checked on top of it: two designs.
    let next = arm_param(domain, &["--timeout-s", "60", "set", "ndo.c", "40"]);
    assert!(next.status.success(), "{}", out_text(&next));
    let said_next = String::from_utf8_lossy(&next.stdout).into_owned();
    assert!(
        said_next.starts_with("ndo.c = 40 (was 30): in effect from cycle "),
        "{said_next}"
    );
    assert!(said_next.contains("(epoch 3)"), "{said_next}");
    let cycle3 = from_cycle(&said_next);
    let now = arm_param(domain, &["get"]);
    let now = String::from_utf8_lossy(&now.stdout).into_owned();
    assert!(now.starts_with("ndo.c = 40 "), "{now}");
    assert!(now.contains("ndo.compensation = on\n"), "in force: {now}");
    assert!(
        now.contains("# pending: ndo.compensation = off from cycle 99999999 (epoch 2)"),
        "{now}"
    );
    assert_eq!(now.matches("parameter epoch 3").count(), 2, "{now}");

    // Ctrl-C ends the run: the summary is written, with the changes.
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(run.0.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
    let st = run.0.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(run.0.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(st.code(), Some(130), "{err}");
    let d = out.join("ndo_on");
    let s = read_summary(&d.join("summary.json")).unwrap();
    let got: Vec<(u32, u64, &str, &str, &str)> = s
        .param_changes
        .iter()
        .map(|c| {
            (
                c.epoch,
                c.cycle,
                c.name.as_str(),
                c.value.as_str(),
                c.previous.as_str(),
            )
        })
        .collect();
    assert_eq!(
        got,
        [
            (1, cycle, "ndo.c", "30", "10"),
            (3, cycle3, "ndo.c", "40", "30")
        ]
    );
    assert_eq!(s.param_changes[0].sim_time_s, cycle as f64 * 1e-3);
    // The change that never came: in the summary, with a warning, and in the table.
    assert_eq!(s.param_unapplied.len(), 1, "{:?}", s.param_unapplied);
    let u = &s.param_unapplied[0];
    assert_eq!(
        (u.epoch, u.at_cycle, u.name.as_str(), u.value.as_str()),
        (2, 99_999_999, "ndo.compensation", "off")
    );
    assert!(
        s.warnings.iter().any(|w| w.contains(
            "ndo.compensation = off (epoch 2) for cycle 99999999 was \
                               committed but not applied"
        )),
        "{:?}",
        s.warnings
    );
    assert!(arm_report::table::results_table(std::slice::from_ref(&s))
        .contains("live change not applied (epoch 2)"),);
    let ctl = stage_summary(&d, Role::Controller);
    assert_eq!(
        ctl.param_changes, s.param_changes,
        "the controller switched at the same cycles"
    );
    assert_eq!(ctl.param_unapplied, s.param_unapplied);
    assert_eq!(
        std::fs::read_to_string(d.join("params.csv")).unwrap(),
        format!(
            "epoch,cycle,t,name,value,previous\n1,{cycle},{},ndo.c,\"30\",\"10\"\n\
             3,{cycle3},{},ndo.c,\"40\",\"30\"\n",
            s.param_changes[0].sim_time_s, s.param_changes[1].sim_time_s
        )
    );
    // The recording: the events at their cycles, and every estimate and command stamped with
    // the epoch it was computed with, switching exactly there.
    let mcap = d.join("run.mcap");
    let ev = events(&mcap, "param_change");
    assert_eq!(ev.len(), 2, "{ev:?}");
    assert_eq!(ev[0]["cycle"].as_u64(), Some(cycle));
    assert!(ev[0]["detail"]
        .as_str()
        .unwrap()
        .starts_with("ndo.c = 30 (was 10)"));
    assert_eq!(ev[1]["cycle"].as_u64(), Some(cycle3));
    for topic in ["/arm/estimate", "/arm/command"] {
        let e = epochs(&mcap, topic);
        assert!(e.len() as u64 > cycle3, "{topic}: {}", e.len());
        for (seq, epoch) in e {
            let want = if seq >= cycle3 {
                3
            } else {
                u64::from(seq >= cycle)
            };
            assert_eq!(epoch, want, "{topic} seq {seq}");
        }
    }
}

/// The script of the lockstep test: a gain, the compensation and the setpoint.
const SCRIPT: &str = r#"
[[change]]
at_cycle = 3000
name = "ndo.c"
value = 30

[[change]]
at_cycle = 6000
name = "lqr.setpoint_rad"
value = [0.2, 0.3]

[[change]]
at_cycle = 9000
name = "ndo.compensation"
value = "off"
"#;

fn lockstep(dir: &Path, cfg: &Path, name: &str, script: Option<&Path>) -> std::path::PathBuf {
    let out = dir.join(name);
    let mut c = lockstep_launcher(&bin_dir(), cfg, &out, &format!("sys_pl_{name}"));
    if let Some(s) = script {
        c.arg("--param-script").arg(s);
    }
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", out_text(&o));
    out.join("ndo_on")
}

#[test]
fn a_scripted_change_in_lockstep_gives_the_same_bytes_twice_and_acts_from_its_cycle() {
    let _turn = serial();
    let dir = tmp("params-lockstep");
    let cfg = scenario_with(&dir, 12.0, &[]);
    let script = dir.join("changes.toml");
    std::fs::write(&script, SCRIPT).unwrap();
    let a = lockstep(&dir, &cfg, "a", Some(&script));
    let b = lockstep(&dir, &cfg, "b", Some(&script));
    let plain = lockstep(&dir, &cfg, "plain", None);
    for f in ["run.csv", "params.csv"] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between two runs of the same script");
    }
    let s = read_summary(&a.join("summary.json")).unwrap();
    let at: Vec<(u32, u64, &str)> = s
        .param_changes
        .iter()
        .map(|c| (c.epoch, c.cycle, c.value.as_str()))
        .collect();
    assert_eq!(
        at,
        [(1, 3000, "30"), (2, 6000, "0.2,0.3"), (3, 9000, "off")]
    );
    assert_eq!(
        stage_summary(&a, Role::Controller).param_changes,
        s.param_changes
    );
    // Nothing changes before the first change's cycle; its cycle already differs. run.csv
    // line 0 is the header, line k + 1 is cycle k.
    let (with, without) = (
        std::fs::read_to_string(a.join("run.csv")).unwrap(),
        std::fs::read_to_string(plain.join("run.csv")).unwrap(),
    );
    let (with, without): (Vec<&str>, Vec<&str>) =
        (with.lines().collect(), without.lines().collect());
    assert_eq!(with.len(), without.len());
    assert_eq!(
        with[..=3000],
        without[..=3000],
        "cycles before 3000 are untouched"
    );
    assert_ne!(with[3001], without[3001], "cycle 3000 runs the new gain");
    // The setpoint moved the arm: 3 s after it, link 2 (run.csv's third column) is near 0.3,
    // without it near 0; after the compensation went off, the disturbance pushes link 1 far
    // from its setpoint again (the paper's NDO-off error).
    let q = |line: &str, i: usize| -> f64 { line.split(',').nth(i).unwrap().parse().unwrap() };
    let header: Vec<&str> = with[0].split(',').collect();
    assert_eq!((header[1], header[2]), ("qL1", "qL2"), "{header:?}");
    assert!((q(with[9000], 2) - 0.3).abs() < 0.1, "{}", with[9000]);
    assert!(q(without[9000], 2).abs() < 0.1, "{}", without[9000]);
    let last = with[with.len() - 1];
    assert!((q(last, 1) - 0.2).abs() > 0.3, "{last}");
    assert!(q(without[without.len() - 1], 1).abs() < 0.1);
    // summary.json takes the steady-state error from the setpoint in force at the end, here
    // the scripted one: max |q_L,i − setpoint_i| over run.csv's last 5 s.
    let check_sse = |run: &Path, lines: &[&str], sp: [f64; 2]| {
        let s = read_summary(&run.join("summary.json")).unwrap();
        assert_eq!(s.setpoint_rad, sp);
        let t_end = q(lines[lines.len() - 1], 0);
        for (i, got) in s.steady_state_error_rad.iter().enumerate() {
            let want = lines[1..]
                .iter()
                .filter(|l| q(l, 0) >= t_end - 5.0)
                .map(|l| (q(l, i + 1) - sp[i]).abs())
                .fold(0.0, f64::max);
            assert!(
                (got - want).abs() < 1e-12,
                "link {}: {got} against {want}",
                i + 1
            );
        }
    };
    check_sse(&a, &with, [0.2, 0.3]);
    check_sse(&plain, &without, [0.0, 0.0]);
}

#[test]
fn a_bad_script_is_refused_before_anything_runs() {
    let dir = tmp("params-bad");
    let cfg = scenario_with(&dir, 1.0, &[]);
    let script = dir.join("bad.toml");
    std::fs::write(
        &script,
        "[[change]]\nat_cycle = 10\nname = \"ndo.c\"\nvalue = 2\n",
    )
    .unwrap();
    let out = dir.join("out");
    let o = launcher_in(&bin_dir(), &cfg, &out, &["--domain", "sys_params_bad"])
        .args(["--mode", "lockstep", "--param-script"])
        .arg(&script)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", out_text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("change 1 (ndo.c = 2)"), "{err}");
    assert!(err.contains("below the tight stability bound"), "{err}");
    assert!(!out.join("ndo_on").join("run.csv").exists(), "nothing ran");
}

/// A lockstep launch of `cfg` with `--param-script script`: its output and whether any
/// process started (a driver log in the run's folder).
fn scripted(dir: &Path, name: &str, cfg: &Path, script: &str) -> (Output, bool) {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, script).unwrap();
    let out = dir.join(name);
    let o = launcher_in(
        &bin_dir(),
        cfg,
        &out,
        &["--domain", &format!("sys_pb_{name}")],
    )
    .args([
        "--mode",
        "lockstep",
        "--ndo",
        "on",
        "--no-plots",
        "--param-script",
    ])
    .arg(&path)
    .output()
    .unwrap();
    let started = out.join("ndo_on").join("driver.log").exists()
        || out.join("ndo_on").join("run.csv").exists();
    (o, started)
}

#[test]
fn a_script_with_a_change_after_the_end_or_too_many_changes_is_refused_before_any_process() {
    let _turn = serial();
    let dir = tmp("params-script-bounds");
    // 1 s at 1 kHz: cycles 0..1000.
    let cfg = scenario_with(&dir, 1.0, &[]);
    let change = |at: u64| format!("[[change]]\nat_cycle = {at}\nname = \"ndo.c\"\nvalue = 30\n");
    let (o, started) = scripted(&dir, "late", &cfg, &change(1000));
    assert_eq!(o.status.code(), Some(1), "{}", out_text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("change 1 (at_cycle 1000) is after the run's end: the run has 1000 cycles"),
        "{err}"
    );
    assert!(!started, "nothing ran: {err}");
    let many: String = (0..17).map(|k| change(10 * k)).collect();
    let (o, started) = scripted(&dir, "many", &cfg, &many);
    assert_eq!(o.status.code(), Some(1), "{}", out_text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("17 changes, but a stage holds at most 16"),
        "{err}"
    );
    assert!(!started, "nothing ran: {err}");
    // 16 are fine, the last one at the last cycle.
    let sixteen: String = (0..15)
        .map(|k| change(10 * k))
        .chain([change(999)])
        .collect();
    let (o, _) = scripted(&dir, "sixteen", &cfg, &sixteen);
    assert!(o.status.success(), "{}", out_text(&o));
}

/// The paper scenario with the observer fed with f̂ (so that the sampled loop has a finite
/// upper end, c ≈ 324 at 1 kHz) and gain `c`, plus `extra` lines under `[ndo]`.
fn fed_scenario(dir: &Path, c: f64, extra: &str) -> std::path::PathBuf {
    let ndo = format!("c = {c}\n{extra}");
    scenario_with(
        dir,
        1.0,
        &[
            (
                "w_diag = [0.0, 0.0, 0.0, 0.0, 50.0, 50.0, 50.0, 50.0]",
                "use_disturbance_estimate = true\nw_diag = [0.0, 0.0, 0.0, 0.0, 50.0, 50.0, 50.0, 50.0]",
            ),
            ("c = 10.0", &ndo),
        ],
    )
}

#[test]
fn a_scenario_with_a_gain_above_the_window_is_refused_unless_allowed_then_warned() {
    let _turn = serial();
    let dir = tmp("params-window");
    let probe = fed_scenario(&dir, 10.0, "");
    let s = arm_control::config::Scenario::from_file(&probe).unwrap();
    let d = arm_control::design::Design::new(&s).unwrap();
    let w = gain_window(&s, &d, Postures::Path);
    let upper = w.upper.unwrap();
    // Inside the loop's window, outside the margin kept below it.
    let c = (0.95 * upper).round();
    assert!(c > w.live_limit() && c < upper);
    let window = w.live_text();
    let run = |name: &str, cfg: &Path| {
        let out = dir.join(name);
        let o = lockstep_launcher(&bin_dir(), cfg, &out, &format!("sys_pw_{name}"))
            .output()
            .unwrap();
        (o, out)
    };
    let refused_dir = dir.join("refused");
    std::fs::create_dir_all(&refused_dir).unwrap();
    let (o, out) = run("refused", &fed_scenario(&refused_dir, c, ""));
    assert_eq!(o.status.code(), Some(1), "{}", out_text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("outside the admissible window {window}")),
        "{window}: {err}"
    );
    assert!(err.contains("allow_gain_outside_window = true"), "{err}");
    assert!(!out.join("ndo_on").join("run.csv").exists(), "nothing ran");

    let allowed_dir = dir.join("allowed");
    std::fs::create_dir_all(&allowed_dir).unwrap();
    let cfg = fed_scenario(&allowed_dir, c, "allow_gain_outside_window = true");
    let (o, out) = run("allowed", &cfg);
    assert!(o.status.success(), "{}", out_text(&o));
    let s = read_summary(&out.join("ndo_on").join("summary.json")).unwrap();
    assert!(
        s.warnings.iter().any(
            |w| w.contains(&format!("outside the admissible window {window}"))
                && w.contains("allow_gain_outside_window = true")
        ),
        "{:?}",
        s.warnings
    );
}

#[test]
fn arm_param_without_a_running_loop_says_so() {
    let o = arm_param("sys_params_none", &["--timeout-s", "0.3", "get"]);
    assert_eq!(o.status.code(), Some(1), "{}", out_text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no answer from the estimator and the controller"),
        "{err}"
    );
    assert!(
        err.contains("is the loop running on this --domain?"),
        "{err}"
    );
}

/// A client that gave up on a slow answer must not hand that answer to the next client: a
/// stage's late reply to a timed-out `Prepare` (here a refusal that takes seconds to
/// compute) arrived at the next `arm-param`'s request and refused a valid change with the
/// other value's reason. Each request now carries a nonce its answer must echo.
#[test]
fn a_late_answer_to_a_client_that_gave_up_never_answers_the_next_one() {
    let _turn = serial();
    let dir = tmp("param-late");
    let cfg = scenario_with(&dir, 20.0, &[]);
    let out = dir.join("out");
    let domain = "sys_param_late";
    let mut run = launcher_in(
        &bin_dir(),
        &cfg,
        &out,
        &[
            "--domain",
            domain,
            "--ndo",
            "on",
            "--no-plots",
            "--no-preflight",
            "--no-record",
        ],
    )
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .unwrap();
    let up = arm_testkit::poll_until(Duration::from_secs(30), || {
        arm_param(domain, &["--timeout-s", "0.5", "get"])
            .status
            .success()
    });
    assert!(up, "the loop never answered");
    // Out of the window: the refusal scans the gain window, which outlasts 0.2 s.
    let gave_up = arm_param(domain, &["--timeout-s", "0.2", "set", "ndo.c", "1e308"]);
    assert_eq!(gave_up.status.code(), Some(1), "{}", out_text(&gave_up));
    let next = arm_param(domain, &["--timeout-s", "30", "set", "ndo.c", "30"]);
    assert!(next.status.success(), "{}", out_text(&next));
    assert!(
        out_text(&next).contains("ndo.c = 30 (was 10)"),
        "{}",
        out_text(&next)
    );
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(run.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    );
    let _ = run.wait();
    let est = stage_summary(&out.join("ndo_on"), Role::Estimator);
    let refused: Vec<&str> = est.param_refused.iter().map(|r| r.value.as_str()).collect();
    assert_eq!(refused, ["1e308"], "{:?}", est.param_refused);
    assert_eq!(est.param_changes.len(), 1, "{:?}", est.param_changes);
}
