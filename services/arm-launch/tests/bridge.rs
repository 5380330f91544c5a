#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! `arm-bridge` with real processes: the launcher's loop in real time, the bridge attached
//! with `--bridge`, and clients that are not ours on the other side:
//!
//! - eclipse-zenoh's Python client in another network namespace (a veth pair between,
//!   `scripts/remote-net.sh`) receives `arm/<domain>/sensor` at the configured rate, with the
//!   values of `run.csv`;
//! - `@foxglove/ws-protocol`'s FoxgloveClient under node subscribes to every channel and gets
//!   them live, and the 3D frames follow q_L;
//! - a remote `arm-param` is refused without credentials, with a wrong password and as a
//!   telemetry-only user, and nothing changes; as a command user the change takes effect,
//!   stamped like a local one;
//! - the bridge killed mid-run leaves the run clean.
//!
//! Needs root (network namespaces), python3 with eclipse-zenoh and node with the clients'
//! packages (`scripts/setup.sh` installs them), as CI has.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use arm_report::summary::read_summary;
use arm_testkit::{json, poll_until, wait_text, Kid};
use common::{bin_dir, csv_rows, launcher_in, scenario_with, serial, tmp};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn clients() -> PathBuf {
    root().join("tools/arm-bridge/clients")
}

/// A second host made by `scripts/remote-net.sh up`, removed on drop.
struct Net {
    name: String,
    subnet: u8,
}

impl Net {
    fn up(name: &str, subnet: u8) -> Net {
        let out = Command::new("bash")
            .arg(root().join("scripts/remote-net.sh"))
            .args(["up", "--name", name, "--subnet", &subnet.to_string()])
            .output()
            .expect("running scripts/remote-net.sh");
        assert!(
            out.status.success(),
            "scripts/remote-net.sh up failed (these tests need root): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Net {
            name: name.to_owned(),
            subnet,
        }
    }

    /// The bridge's endpoint, on this side of the pair.
    fn endpoint(&self) -> String {
        format!("tcp/10.77.{}.1:7447", self.subnet)
    }

    /// `ip netns exec <ns>` and then `cmd`.
    fn exec(&self) -> Vec<String> {
        vec![
            "netns".into(),
            "exec".into(),
            format!("arm-remote-{}", self.name),
        ]
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        let _ = Command::new("bash")
            .arg(root().join("scripts/remote-net.sh"))
            .args(["down", "--name", &self.name])
            .status();
    }
}

fn require_bins() {
    assert!(
        bin_dir().join("arm-bridge").is_file(),
        "arm-bridge not built: run `cargo build --workspace --bins` first (scripts/test.sh does)"
    );
}

/// A realtime launch of `cfg` with the NDO on and the bridge, which gets `bridge` arguments.
fn launch(cfg: &Path, out: &Path, domain: &str, bridge: &[String]) -> Command {
    let mut c = launcher_in(
        &bin_dir(),
        cfg,
        out,
        &[
            "--domain",
            domain,
            "--ndo",
            "on",
            "--no-plots",
            "--no-preflight",
            "--bridge",
        ],
    );
    c.args(bridge.iter().map(|a| format!("--bridge-arg={a}")));
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c
}

/// The lines a listener wrote on `key`: (receipt ns, message).
fn listened(path: &Path, key: &str) -> Vec<(u64, serde_json::Value)> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .filter_map(|l| {
            let mut f = l.splitn(3, ' ');
            let (rx, k, body) = (f.next()?, f.next()?, f.next()?);
            (k == key).then(|| (rx.parse().unwrap(), serde_json::from_str(body).unwrap()))
        })
        .collect()
}

fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn a_zenoh_client_on_another_host_gets_the_sensor_at_the_rate_with_run_csv_values() {
    let _turn = serial();
    require_bins();
    let dir = tmp("bridge-zenoh");
    let net = Net::up(&format!("z{}", std::process::id() % 100_000), 11);
    let cfg = scenario_with(&dir, 6.0, &[]);
    let out = dir.join("out");
    let domain = "sys_bridge_zenoh";
    let heard = dir.join("sensor.lines");
    let alive = dir.join("alive.txt");
    let mut py: Vec<String> = net.exec();
    py.extend(
        [
            "python3",
            clients().join("zenoh_listen.py").to_str().unwrap(),
            "--connect",
            &net.endpoint(),
            "--key",
            &format!("arm/{domain}/sensor"),
            "--out",
            heard.to_str().unwrap(),
            "--idle-s",
            "2",
            "--max-s",
            "90",
            "--alive",
            &format!("arm/{domain}/bridge"),
            "--alive-out",
            alive.to_str().unwrap(),
        ]
        .map(String::from),
    );
    let py_args: Vec<&str> = py.iter().map(String::as_str).collect();
    let mut listener = Kid::spawn(Path::new("/usr/sbin/ip"), &py_args, &dir, "listener");
    let bridge = [
        format!("--listen={}", net.endpoint()),
        "--rate=200".into(),
        "--no-foxglove".into(),
    ];
    let run = launch(&cfg, &out, domain, &bridge).output().unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let st = listener.wait_for(Duration::from_secs(30));
    assert!(st.success(), "{}", read(&dir.join("listener.err")));
    let got = listened(&heard, &format!("arm/{domain}/sensor"));
    let csv: HashMap<u64, HashMap<String, f64>> = csv_rows(&out.join("ndo_on/run.csv"))
        .into_iter()
        .map(|r| (r["seq"] as u64, r))
        .collect();
    // Every 5th tick of the 1 kHz loop, none missing from the first one heard to the last.
    let seqs: Vec<u64> = got
        .iter()
        .map(|(_, m)| m["seq"].as_u64().unwrap())
        .collect();
    assert!(
        seqs.len() >= 600,
        "only {} samples heard of ~1200",
        seqs.len()
    );
    assert!(
        seqs.iter().all(|s| s % 5 == 0),
        "not the 200 Hz ticks: {seqs:?}"
    );
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 5),
        "gaps or repeats: {seqs:?}"
    );
    for (_, m) in &got {
        let row = &csv[&m["seq"].as_u64().unwrap()];
        let (ql, qa) = (f64s(&m["link_pos_rad"]), f64s(&m["motor_pos_rad"]));
        let want = [row["qL1"], row["qL2"], row["qa1"], row["qa2"]];
        assert_eq!([ql[0], ql[1], qa[0], qa[1]], want, "seq {}", m["seq"]);
        assert_eq!(m["sim_time_s"].as_f64().unwrap(), row["t"]);
    }
    let stats = json(&out.join("ndo_on/bridge.json"));
    assert!(
        stats["forwarded"]["decimated"].as_u64().unwrap() > 0,
        "{stats}"
    );
    // The bridge's liveliness token, as another host's zenoh sees it.
    assert_eq!(read(&alive).trim(), format!("arm/{domain}/bridge"));
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

/// `arm-param` in the remote namespace through the bridge, with `creds` (user, password
/// file) if any.
fn remote_param(
    net: &Net,
    domain: &str,
    creds: Option<(&str, &Path)>,
    timeout_s: &str,
    args: &[&str],
) -> Output {
    let mut c = Command::new("ip");
    c.args(net.exec()).arg(bin_dir().join("arm-param")).args([
        "--domain",
        domain,
        "--connect",
        &net.endpoint(),
        "--timeout-s",
        timeout_s,
    ]);
    if let Some((user, pw)) = creds {
        c.args(["--user", user, "--password-file"]).arg(pw);
    }
    c.args(args).output().unwrap()
}

fn access_files(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    use std::os::unix::fs::PermissionsExt;
    let users = dir.join("users.txt");
    std::fs::write(&users, "viewer:view-pw\noperator:op-pw\n").unwrap();
    std::fs::set_permissions(&users, std::fs::Permissions::from_mode(0o600)).unwrap();
    let access = dir.join("access.toml");
    std::fs::write(
        &access,
        "users_file = \"users.txt\"\ntelemetry = [\"viewer\"]\ncommand = [\"operator\"]\n",
    )
    .unwrap();
    let (op, bad) = (dir.join("op.pw"), dir.join("bad.pw"));
    std::fs::write(&op, "op-pw\n").unwrap();
    std::fs::write(&bad, "guess\n").unwrap();
    let viewer = dir.join("viewer.pw");
    std::fs::write(&viewer, "view-pw\n").unwrap();
    (access, op, bad)
}

#[test]
fn remote_arm_param_needs_credentials_and_a_command_user_and_then_acts_like_a_local_one() {
    let _turn = serial();
    require_bins();
    let dir = tmp("bridge-auth");
    let net = Net::up(&format!("a{}", std::process::id() % 100_000), 12);
    let cfg = scenario_with(&dir, 12.0, &[]);
    let out = dir.join("out");
    let domain = "sys_bridge_auth";
    let (access, op, bad) = access_files(&dir);
    let bridge = [
        format!("--listen={}", net.endpoint()),
        format!("--access={}", access.display()),
        "--no-foxglove".into(),
    ];
    let mut run = launch(&cfg, &out, domain, &bridge).spawn().unwrap();
    // The loop is running once the stages answer a local get.
    let param = bin_dir().join("arm-param");
    let up = poll_until(Duration::from_secs(30), || {
        Command::new(&param)
            .args(["--domain", domain, "--timeout-s", "0.5", "get"])
            .output()
            .is_ok_and(|o| {
                o.status.success() && String::from_utf8_lossy(&o.stdout).contains("at cycle")
            })
    });
    assert!(up, "the loop never answered locally");
    let set = ["set", "ndo.c", "30"];
    let viewer = dir.join("viewer.pw");
    let attempts: [(&str, Option<(&str, &Path)>); 3] = [
        ("no credentials", None),
        ("a wrong password", Some(("operator", &bad))),
        ("a telemetry-only user", Some(("viewer", &viewer))),
    ];
    for (what, creds) in attempts {
        let o = remote_param(&net, domain, creds, "3", &set);
        assert!(
            !o.status.success(),
            "{what}: a remote set went through: {}",
            String::from_utf8_lossy(&o.stdout)
        );
        eprintln!("{what}: {}", String::from_utf8_lossy(&o.stderr).trim());
    }
    // Refused by validation, with the stages' reason, through the bridge.
    let o = remote_param(
        &net,
        domain,
        Some(("operator", &op)),
        "20",
        &["set", "ndo.c", "1e308"],
    );
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = remote_param(&net, domain, Some(("operator", &op)), "20", &set);
    let said = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let cycle: u64 = said
        .split("from cycle ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no cycle in {said:?}"));
    // Goals take the same way (arm-move --connect); this scenario has no [motion], and the
    // stages' refusal comes back through the bridge.
    let o = Command::new("ip")
        .args(net.exec())
        .arg(bin_dir().join("arm-move"))
        .args([
            "--domain",
            domain,
            "--connect",
            &net.endpoint(),
            "--user",
            "operator",
        ])
        .arg("--password-file")
        .arg(&op)
        .args(["to", "0.2,0.1"])
        .output()
        .unwrap();
    let why = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(2) && why.contains("has no motion"),
        "{o:?}"
    );
    let o = remote_param(&net, domain, Some(("operator", &op)), "20", &["get"]);
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("ndo.c = 30"),
        "{o:?}"
    );
    let st = run.wait().unwrap();
    assert!(st.success(), "the run ended {st}");
    // Exactly one change, stamped as a local one is: epoch 1 at the cycle the tool printed.
    let s = read_summary(&out.join("ndo_on/summary.json")).unwrap();
    let est = common::stage_summary(&out.join("ndo_on"), arm_schema::Role::Estimator);
    assert_eq!(est.param_changes.len(), 1, "{:?}", est.param_changes);
    let c = &est.param_changes[0];
    assert_eq!(
        (c.epoch, c.cycle, c.name.as_str(), c.value.as_str()),
        (1, cycle, "ndo.c", "30")
    );
    assert!(s.safe_stop.is_none() && s.completed, "{:?}", s.safe_stop);
    let stats = json(&out.join("ndo_on/bridge.json"));
    assert_eq!(stats["param_changes"], 1, "{stats}");
    assert_eq!(stats["param_refused"], 1, "{stats}");
    assert!(stats["sessions_refused"].as_u64().unwrap() >= 2, "{stats}");
    assert!(stats["acl_denied"].as_u64().unwrap() >= 1, "{stats}");
    wait_text(
        &out.join("ndo_on/bridge.log"),
        "zenoh refused remote access",
        Duration::ZERO,
    );
}

#[test]
fn a_foxglove_client_gets_every_channel_live_and_the_frames_follow_the_links() {
    let _turn = serial();
    require_bins();
    let dir = tmp("bridge-foxglove");
    let src = root().join("config/paper_tracking.toml");
    let cfg = dir.join("tracking.toml");
    let text = std::fs::read_to_string(src).unwrap();
    std::fs::write(&cfg, text.replace("duration_s = 40.0", "duration_s = 6.0")).unwrap();
    let out = dir.join("out");
    let domain = "sys_bridge_fox";
    let heard = dir.join("foxglove.lines");
    let port = 18_000 + (std::process::id() % 1000) as u16;
    let url = format!("ws://127.0.0.1:{port}");
    let script = clients().join("foxglove_listen.mjs");
    let args = [
        script.to_str().unwrap(),
        "--url",
        &url,
        "--out",
        heard.to_str().unwrap(),
        "--idle-s",
        "2",
        "--max-s",
        "90",
    ];
    let mut node = Kid::spawn(Path::new("/usr/bin/node"), &args, &dir, "node");
    let bridge = [format!("--foxglove=127.0.0.1:{port}"), "--no-zenoh".into()];
    let run = launch(&cfg, &out, domain, &bridge).output().unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        node.wait_for(Duration::from_secs(30)).success(),
        "{}",
        read(&dir.join("node.err"))
    );
    let lines: Vec<serde_json::Value> = read(&heard)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut per_topic: HashMap<String, Vec<&serde_json::Value>> = HashMap::new();
    for l in &lines {
        per_topic
            .entry(l["topic"].as_str().unwrap().to_owned())
            .or_default()
            .push(&l["msg"]);
    }
    for t in [
        "/arm/sensor",
        "/arm/estimate",
        "/arm/command",
        "/arm/events",
        "/arm/motion",
        "/tf",
        "/arm/scene",
    ] {
        assert!(
            per_topic.get(t).is_some_and(|v| !v.is_empty()),
            "nothing on {t}: {:?}",
            per_topic.keys()
        );
    }
    // Each frame message's link1 turns by the q_L1 of the sensor sample it was made from
    // (same stamp), and the frames move as the arm does.
    let q_by_stamp: HashMap<u64, f64> = per_topic["/arm/sensor"]
        .iter()
        .map(|m| {
            (
                m["t_publish_ns"].as_u64().unwrap(),
                f64s(&m["link_pos_rad"])[0],
            )
        })
        .collect();
    let mut angles = Vec::new();
    for tf in &per_topic["/tf"] {
        let t = tf["transforms"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["child_frame_id"] == "link1")
            .expect("a link1 transform");
        let ns = t["timestamp"]["seconds"].as_u64().unwrap() * 1_000_000_000
            + t["timestamp"]["nanos"].as_u64().unwrap();
        let r = &t["rotation"];
        let angle = 2.0 * r["z"].as_f64().unwrap().atan2(r["w"].as_f64().unwrap());
        let q = q_by_stamp[&ns];
        assert!((angle - q).abs() < 1e-9, "link1 at {angle} for q_L1 = {q}");
        angles.push(angle);
    }
    let span = angles.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - angles.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(
        angles.len() >= 100 && span > 0.1,
        "{} frames over {span} rad",
        angles.len()
    );
}

#[test]
fn the_bridge_killed_mid_run_leaves_the_run_clean() {
    let _turn = serial();
    require_bins();
    let dir = tmp("bridge-killed");
    let cfg = scenario_with(&dir, 6.0, &[]);
    let out = dir.join("out");
    let domain = "sys_bridge_killed";
    let port = 19_000 + (std::process::id() % 1000) as u16;
    let bridge = [
        format!("--listen=tcp/127.0.0.1:{}", port + 1),
        format!("--foxglove=127.0.0.1:{port}"),
    ];
    let mut run = launch(&cfg, &out, domain, &bridge).spawn().unwrap();
    let log = out.join("ndo_on/bridge.log");
    wait_text(&log, "Foxglove live server up", Duration::from_secs(30));
    std::thread::sleep(Duration::from_secs(2));
    let st = Command::new("pkill")
        .args(["-KILL", "-f", &format!("arm-bridge --domain {domain}")])
        .status()
        .unwrap();
    assert!(st.success(), "no bridge to kill");
    let st = run.wait().unwrap();
    assert!(st.success(), "the run ended {st}");
    let s = read_summary(&out.join("ndo_on/summary.json")).unwrap();
    assert!(s.safe_stop.is_none() && s.completed, "{:?}", s.safe_stop);
    assert!(
        s.warnings.iter().any(|w| w.contains("bridge failed")),
        "the bridge's end is reported: {:?}",
        s.warnings
    );
    assert!(
        !s.warnings.iter().any(|w| w.starts_with("recording")),
        "{:?}",
        s.warnings
    );
}
