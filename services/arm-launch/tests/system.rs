#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! System tests: the real binaries over real iceoryx2 shared memory, each test on its own
//! domain so they can run in parallel. No mocks of the IPC.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Once;

mod common;
use common::{scenario_with, serial, tmp, wait_rows};
use std::time::Duration;

fn bin_dir() -> PathBuf {
    let launch = PathBuf::from(env!("CARGO_BIN_EXE_arm-launch"));
    let dir = launch.parent().unwrap().to_path_buf();
    static BUILD: Once = Once::new();
    BUILD.call_once(|| {
        if !dir.join("arm-plant").exists()
            || !dir.join("arm-estimator").exists()
            || !dir.join("arm-controller").exists()
        {
            let st = Command::new(env!("CARGO"))
                .args([
                    "build",
                    "-p",
                    "arm-plant",
                    "-p",
                    "arm-estimator",
                    "-p",
                    "arm-controller",
                ])
                .status()
                .unwrap();
            assert!(st.success(), "building the service binaries failed");
        }
    });
    dir
}

fn scenario(dir: &Path, duration_s: f64) -> PathBuf {
    scenario_with(dir, duration_s, &[])
}

fn launch(dir: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_arm-launch"))
        .arg("--bin-dir")
        .arg(bin_dir())
        .args(extra)
        .output()
        .unwrap_or_else(|e| panic!("running arm-launch in {}: {e}", dir.display()))
}

fn processes_of_domain(domain: &str) -> Vec<String> {
    let out = Command::new("ps")
        .args(["-eo", "pid,args"])
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.contains(&format!("--domain {domain} ")) && !l.contains("ps -eo"))
        .map(str::to_owned)
        .collect()
}

/// SHA-256 of the paper scenario's lockstep `run.csv`, recorded from the build before the
/// service-skeleton restructuring: a refactor of the loop must not change one byte. A change
/// of the maths or the CSV format that is meant to change the numbers updates these values
/// (and says so in its commit).
fn golden_run_csv_sha256(run: &str) -> &'static str {
    match run {
        "ndo_on" => "5093a5a9b0158395f072428d71c2846dc705ab87eb9d5726ad74bcb7e0e119b2",
        "ndo_off" => "1c9f33dcfeb292e9d98bde7ad79a7e21dbc75d8c17296e54fa43c4354041cb9c",
        other => panic!("no recorded run.csv for {other}"),
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[test]
fn lockstep_run_is_byte_identical_to_in_process_simulation_and_repeatable() {
    let _serial = serial();
    let d = tmp("lockstep");
    let cfg = scenario(&d, 20.0);
    let cfgs = cfg.to_str().unwrap();
    let a = d.join("a");
    let b = d.join("b");
    let r = d.join("ref");
    for (out, mode) in [(&a, "lockstep"), (&b, "lockstep")] {
        let o = launch(
            &d,
            &[
                "--config",
                cfgs,
                "--out",
                out.to_str().unwrap(),
                "--mode",
                mode,
                "--domain",
                "sys_lockstep",
                "--no-plots",
            ],
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let o = launch(
        &d,
        &[
            "--config",
            cfgs,
            "--out",
            r.to_str().unwrap(),
            "--in-process",
            "--no-plots",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for run in ["ndo_on", "ndo_off"] {
        let fa = std::fs::read(a.join(run).join("run.csv")).unwrap();
        let fb = std::fs::read(b.join(run).join("run.csv")).unwrap();
        let fr = std::fs::read(r.join(run).join("run.csv")).unwrap();
        assert_eq!(
            fa.iter().filter(|c| **c == b'\n').count(),
            20_001,
            "{run}: header + 20000 rows"
        );
        assert!(fa == fb, "{run}: two lockstep runs differ");
        assert!(
            fa == fr,
            "{run}: lockstep differs from the in-process simulator"
        );
        assert_eq!(
            sha256_hex(&fa),
            golden_run_csv_sha256(run),
            "{run}: run.csv is not byte-identical to the recorded paper run"
        );
        // The summary's steady-state errors are the control core's.
        let s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(a.join(run).join("summary.json")).unwrap())
                .unwrap();
        let sref: serde_json::Value =
            serde_json::from_slice(&std::fs::read(r.join(run).join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(s["steady_state_error_rad"], sref["steady_state_error_rad"]);
        assert_eq!(s["mode"], "lockstep");
        assert_eq!(s["lost_samples"], 0);
        assert!(s["safe_stop"].is_null());
        assert!(s["latency_ns"]["loop"]["count"].as_u64().unwrap() == 20_000);
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn realtime_paper_run_matches_the_control_core_steady_state() {
    let _serial = serial();
    let d = tmp("realtime");
    let cfg = scenario(&d, 20.0);
    let out = d.join("rt");
    let o = launch(
        &d,
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--ndo",
            "on",
            "--domain",
            "sys_realtime",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("ndo_on/summary.json")).unwrap()).unwrap();
    let run = arm_control::sim::simulate(
        &arm_control::config::Scenario::from_file(&cfg).unwrap(),
        true,
    )
    .unwrap();
    let reference = run.steady_state_error(5.0);
    for (i, r) in reference.iter().enumerate() {
        let got = s["steady_state_error_rad"][i].as_f64().unwrap();
        // Realtime holds a late command's predecessor for a period (a deadline miss; a few
        // in 20,000 cycles, isolated), so it may differ slightly from the reference.
        assert!(
            (got - r).abs() < 0.1 * r + 1e-3,
            "link {}: realtime {got} vs in-process {r}",
            i + 1
        );
    }
    assert_eq!(s["mode"], "realtime");
    // The simulated arm counts the ticks it ran, so a host pause of it (all three share
    // core 0) is no stale command; a safe stop here is a defect, not the host.
    assert!(s["safe_stop"].is_null(), "{}", s["safe_stop"]);
    assert!(s["deadline_misses"].as_u64().is_some());
    for hop in [
        "plant_to_estimator",
        "estimator_to_controller",
        "controller_to_plant",
        "loop",
    ] {
        assert!(s["latency_ns"][hop]["p50"].as_u64().unwrap() > 0, "{hop}");
    }
    // The plots of Fig. 4-15 were written.
    let plots: Vec<_> = std::fs::read_dir(out.join("plots")).unwrap().collect();
    assert!(plots.len() >= 7);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn sigint_to_the_launcher_keeps_complete_logs_and_leaves_no_process() {
    let _serial = serial();
    let d = tmp("sigint");
    let cfg = scenario(&d, 60.0);
    let out = d.join("o");
    let domain = "sys_sigint";
    let child = Command::new(env!("CARGO_BIN_EXE_arm-launch"))
        .arg("--bin-dir")
        .arg(bin_dir())
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--ndo",
            "on",
            "--domain",
            domain,
            "--no-plots",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Let it run 1500 cycles of the 60 s scenario (counted in its log, not timed), then
    // Ctrl-C the launcher alone.
    let log = out.join("ndo_on/plant.csv");
    wait_rows(&log, 1500, Duration::from_secs(120));
    let st = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let out_o = child.wait_with_output().unwrap();
    assert_eq!(
        out_o.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out_o.stderr)
    );
    assert!(
        processes_of_domain(domain).is_empty(),
        "left behind: {:?}",
        processes_of_domain(domain)
    );
    // Every cycle the plant ran is in run.csv, with the estimator's columns filled in.
    let run = arm_report::csv::read_run_csv(&out.join("ndo_on/run.csv")).unwrap();
    assert!(
        run.records.len() > 1000 && run.records.len() < 60_000,
        "{}",
        run.records.len()
    );
    for (k, r) in run.records.iter().enumerate() {
        assert_eq!(r.seq, k as u64, "no gaps");
    }
    let last = run.records.last().unwrap();
    assert!(
        last.fhat_l[0].is_finite(),
        "estimator log complete up to the last cycle"
    );
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("ndo_on/summary.json")).unwrap()).unwrap();
    assert!(s["warnings"].to_string().contains("interrupted"));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn sigkilled_run_leftovers_are_cleaned_at_next_start() {
    let _serial = serial();
    let d = tmp("sigkill");
    let cfg = scenario(&d, 30.0);
    let domain = "sys_sigkill";
    let logs = d.join("k");
    // Start the three services by hand and SIGKILL them all mid-run.
    let common = |extra: &[&str]| {
        let mut v: Vec<String> = [
            "--config",
            cfg.to_str().unwrap(),
            "--domain",
            domain,
            "--log-dir",
            logs.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let mut kids = Vec::new();
    for (name, extra) in [
        ("arm-estimator", vec![]),
        ("arm-controller", vec![]),
        ("arm-plant", vec![]),
    ] {
        kids.push(
            Command::new(bin_dir().join(name))
                .args(common(&extra))
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
    }
    // Mid-run: the loop runs (rows in the plant's log), so all three have their nodes and
    // ports. Counted, not timed.
    wait_rows(&logs.join("plant.csv"), 200, Duration::from_secs(60));
    for k in &mut kids {
        k.kill().unwrap();
        k.wait().unwrap();
    }
    let leftovers = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(&format!("{domain}."))
        })
        .count();
    assert!(leftovers > 0, "SIGKILL should leave shared memory behind");
    // The next run in the same domain starts, cleans up, logs it, and completes.
    let out = d.join("o");
    let o = launch(
        &d,
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--ndo",
            "on",
            "--domain",
            domain,
            "--mode",
            "lockstep",
            "--no-plots",
            "--cycles",
            "2000",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let logs: String = ["estimator", "controller", "plant"]
        .iter()
        .map(|n| std::fs::read_to_string(out.join(format!("ndo_on/{n}.log"))).unwrap())
        .collect();
    assert!(
        logs.contains("stale"),
        "the run log says that stale resources were removed:\n{logs}"
    );
    let run = arm_report::csv::read_run_csv(&out.join("ndo_on/run.csv")).unwrap();
    assert_eq!(run.records.len(), 2000);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn mismatched_contract_version_is_refused_with_a_clear_error() {
    let _serial = serial();
    let d = tmp("contract");
    let cfg = scenario(&d, 5.0);
    let out = d.join("o");
    // The plant stamps its samples with contract v99: the estimator must refuse them and the
    // launcher must stop the rest and show that error.
    let o = launch(
        &d,
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--ndo",
            "on",
            "--domain",
            "sys_contract",
            "--mode",
            "lockstep",
            "--no-plots",
            "--driver-arg=--contract-version-for-test=99",
        ],
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("estimator failed"), "{err}");
    assert!(err.contains("contract v99"), "{err}");
    assert!(processes_of_domain("sys_contract").is_empty());
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn invalid_config_is_refused_by_every_process_with_the_field_named() {
    let _serial = serial();
    let d = tmp("badcfg");
    let p = d.join("bad.toml");
    std::fs::write(
        &p,
        arm_control::config::PAPER_TWO_LINK_TOML
            .replace("link_mass_kg = [2.0, 2.0]", "link_mass_kg = [2.0, -2.0]"),
    )
    .unwrap();
    for name in ["arm-plant", "arm-estimator", "arm-controller", "arm-launch"] {
        let exe = if name == "arm-launch" {
            PathBuf::from(env!("CARGO_BIN_EXE_arm-launch"))
        } else {
            bin_dir().join(name)
        };
        let o = Command::new(exe)
            .args(["--config", p.to_str().unwrap(), "--domain", "sys_badcfg"])
            .output()
            .unwrap();
        assert!(!o.status.success(), "{name} accepted a bad config");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("arm.link_mass_kg[1] = -2"), "{name}: {err}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}
