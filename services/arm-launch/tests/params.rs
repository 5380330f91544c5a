#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! Live parameters in real runs (real processes, real iceoryx2 request-response): `arm-param`
//! against a realtime run, and `--param-script` in lockstep, where the same script must give
//! the same bytes.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use arm_report::summary::read_summary;
use arm_schema::Role;
use serde_json::Value;

mod common;
use common::{bin_dir, launcher_in, scenario_with, serial, stage_summary, tmp};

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

#[test]
fn arm_param_changes_a_realtime_run_at_a_stamped_cycle_and_refuses_below_the_bound() {
    let _turn = serial();
    let dir = tmp("params-rt");
    let cfg = scenario_with(&dir, 5.0, &[]);
    let out = dir.join("out");
    let domain = "sys_params_rt";
    let mut run = launcher_in(&bin_dir(), &cfg, &out, &["--domain", domain])
        .args(["--ndo", "on", "--no-plots", "--no-preflight"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until both stages answer with a cycle: the loop runs.
    let t0 = Instant::now();
    let listing = loop {
        let o = arm_param(domain, &["--timeout-s", "1", "get"]);
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        if o.status.success() && text.matches(": at cycle").count() == 2 {
            break text;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "{}", out_text(&o));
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
    let still = arm_param(domain, &["get"]);
    let still = String::from_utf8_lossy(&still.stdout);
    assert!(still.starts_with("ndo.c = 10 "), "{still}");
    assert_eq!(still.matches("parameter epoch 0").count(), 2, "{still}");

    // Accepted: in effect on both stages from one cycle, which `set` prints.
    let set = arm_param(domain, &["set", "ndo.c", "30"]);
    assert!(set.status.success(), "{}", out_text(&set));
    let said = String::from_utf8_lossy(&set.stdout).into_owned();
    assert!(
        said.starts_with("ndo.c = 30 (was 10): in effect from cycle "),
        "{said}"
    );
    let cycle: u64 = said
        .split("from cycle ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .unwrap()
        .parse()
        .unwrap();
    assert!(said.contains("(epoch 1)"), "{said}");

    let st = run.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(run.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(st.success(), "{err}");
    let d = out.join("ndo_on");
    let s = read_summary(&d.join("summary.json")).unwrap();
    assert_eq!(s.param_changes.len(), 1, "{:?}", s.param_changes);
    let c = &s.param_changes[0];
    assert_eq!(
        (
            c.epoch,
            c.cycle,
            c.name.as_str(),
            c.value.as_str(),
            c.previous.as_str()
        ),
        (1, cycle, "ndo.c", "30", "10")
    );
    assert_eq!(c.sim_time_s, cycle as f64 * 1e-3);
    assert!(s.completed, "{:?}", s.warnings);
    let ctl = stage_summary(&d, Role::Controller);
    assert_eq!(
        ctl.param_changes, s.param_changes,
        "the controller switched at the same cycle"
    );
    assert_eq!(
        std::fs::read_to_string(d.join("params.csv")).unwrap(),
        format!(
            "epoch,cycle,t,name,value,previous\n1,{cycle},{},ndo.c,\"30\",\"10\"\n",
            c.sim_time_s
        )
    );
    // The recording: the event at its cycle, and every estimate and command stamped with the
    // epoch it was computed with, switching exactly there.
    let mcap = d.join("run.mcap");
    let ev = events(&mcap, "param_change");
    assert_eq!(ev.len(), 1, "{ev:?}");
    assert_eq!(ev[0]["cycle"].as_u64(), Some(cycle));
    assert!(ev[0]["detail"]
        .as_str()
        .unwrap()
        .starts_with("ndo.c = 30 (was 10)"));
    for topic in ["/arm/estimate", "/arm/command"] {
        let e = epochs(&mcap, topic);
        assert_eq!(e.len(), 5000, "{topic}");
        for (seq, epoch) in e {
            assert_eq!(epoch, u64::from(seq >= cycle), "{topic} seq {seq}");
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
    let mut c = launcher_in(
        &bin_dir(),
        cfg,
        &out,
        &["--domain", &format!("sys_pl_{name}")],
    );
    c.args([
        "--mode",
        "lockstep",
        "--ndo",
        "on",
        "--no-plots",
        "--no-record",
    ]);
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
