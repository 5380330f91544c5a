#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! System tests: the real binaries over real iceoryx2 shared memory, each test on its own
//! domain so they can run in parallel. No mocks of the IPC.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::MutexGuard;
use std::time::Duration;

use arm_report::summary::{read_summary, Summary};

mod common;
use common::{
    bin_dir, golden_run_csv_sha256, launcher_in, scenario_with, serial, sha256_hex, tmp, wait_rows,
    Proc,
};

/// One test's temp folder and paper scenario, its turn (`serial`) held while it lives.
struct Case {
    _serial: MutexGuard<'static, ()>,
    dir: arm_testkit::TmpDir,
    cfg: PathBuf,
}

impl Case {
    fn new(name: &str, duration_s: f64) -> Self {
        let serial = serial();
        let dir = tmp(name);
        let cfg = scenario_with(&dir, duration_s, &[]);
        Self {
            _serial: serial,
            dir,
            cfg,
        }
    }
}

/// `arm-launch --bin-dir <the services> --config <cfg> --out <out> <extra>`.
fn launcher(cfg: &Path, out: &Path, extra: &[&str]) -> Command {
    launcher_in(&bin_dir(), cfg, out, extra)
}

/// Runs the launcher to its end.
fn launch(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    launcher(cfg, out, extra)
        .output()
        .unwrap_or_else(|e| panic!("running arm-launch into {}: {e}", out.display()))
}

/// Runs the launcher to its end and asserts that it succeeded.
fn launch_ok(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    let o = launch(cfg, out, extra);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// `out/<run>/summary.json`, read back as the report crate writes it.
fn summary(out: &Path, run: &str) -> Summary {
    let p = out.join(run).join("summary.json");
    read_summary(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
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

#[test]
fn lockstep_run_is_byte_identical_to_in_process_simulation_and_repeatable() {
    let c = Case::new("lockstep", 20.0);
    let (cfg, a, b, r) = (&c.cfg, c.dir.join("a"), c.dir.join("b"), c.dir.join("ref"));
    for out in [&a, &b] {
        let lockstep = [
            "--mode",
            "lockstep",
            "--domain",
            "sys_lockstep",
            "--no-plots",
        ];
        launch_ok(cfg, out, &lockstep);
    }
    launch_ok(cfg, &r, &["--in-process", "--no-plots"]);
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
        let s = summary(&a, run);
        let sref = summary(&r, run);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&s.steady_state_error_rad),
            bits(&sref.steady_state_error_rad)
        );
        assert_eq!(s.mode.as_deref(), Some("lockstep"));
        assert_eq!(s.lost_samples, Some(0));
        assert!(s.safe_stop.is_none());
        assert_eq!(s.latency_ns.as_ref().unwrap()["loop"].count, 20_000);
    }
}

/// A scenario shipped in `config/`.
fn shipped(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config")
        .join(name)
}

/// The claim of issue 12 and of the paper (steady-state error below 0.02 rad on both links,
/// NDO RMS error on link 1 below 1 N m) on the realistic arm with the designed gain, through
/// the three processes in lockstep (byte-identical to the in-process run, encoder noise
/// included) and in realtime. The realistic arm with the paper's gain is run once in lockstep
/// for the same identity and to show it does not reach the claim.
#[test]
fn realistic_arm_with_the_designed_gain_holds_the_papers_claim_in_lockstep_and_realtime() {
    let c = Case::new("realistic", 20.0);
    let claim = |s: &Summary, what: &str| {
        for (i, e) in s.steady_state_error_rad.iter().enumerate() {
            assert!(*e < 0.02, "{what}: link {} steady-state error {e}", i + 1);
        }
        let rms = s.ndo_rms_error[0];
        assert!(rms < 1.0, "{what}: NDO RMS error on link 1 {rms}");
        assert!(s.safe_stop.is_none(), "{what}: {:?}", s.safe_stop);
    };
    for (file, reaches) in [
        ("paper_realistic.toml", false),
        ("paper_realistic_tuned.toml", true),
    ] {
        let cfg = shipped(file);
        let (ls, rf) = (
            c.dir.join(format!("ls-{file}")),
            c.dir.join(format!("ref-{file}")),
        );
        let lockstep = [
            "--mode",
            "lockstep",
            "--ndo",
            "on",
            "--domain",
            "sys_real",
            "--no-plots",
        ];
        launch_ok(&cfg, &ls, &lockstep);
        launch_ok(&cfg, &rf, &["--in-process", "--ndo", "on", "--no-plots"]);
        let fa = std::fs::read(ls.join("ndo_on/run.csv")).unwrap();
        let fr = std::fs::read(rf.join("ndo_on/run.csv")).unwrap();
        assert!(
            fa == fr,
            "{file}: lockstep differs from the in-process simulator"
        );
        let s = summary(&ls, "ndo_on");
        if reaches {
            claim(&s, file);
        } else {
            assert!(
                s.steady_state_error_rad.iter().any(|e| *e > 0.02),
                "{file}: the paper's gain was expected to miss 0.02 rad: {:?}",
                s.steady_state_error_rad
            );
        }
    }
    let rt = c.dir.join("rt");
    let realtime = ["--ndo", "on", "--domain", "sys_real_rt", "--no-plots"];
    launch_ok(&shipped("paper_realistic_tuned.toml"), &rt, &realtime);
    let s = summary(&rt, "ndo_on");
    assert_eq!(s.mode.as_deref(), Some("realtime"));
    claim(&s, "realtime");
}

#[test]
fn realtime_paper_run_matches_the_control_core_steady_state() {
    let c = Case::new("realtime", 20.0);
    let out = c.dir.join("rt");
    launch_ok(&c.cfg, &out, &["--ndo", "on", "--domain", "sys_realtime"]);
    let s = summary(&out, "ndo_on");
    let scenario = arm_control::config::Scenario::from_file(&c.cfg).unwrap();
    let run = arm_control::sim::simulate(&scenario, true).unwrap();
    let reference = run.steady_state_error(5.0, &scenario.setpoint());
    for (i, r) in reference.iter().enumerate() {
        let got = s.steady_state_error_rad[i];
        // Realtime holds a late command's predecessor for a period (a deadline miss; a few
        // in 20,000 cycles, isolated), so it may differ slightly from the reference.
        assert!(
            (got - r).abs() < 0.1 * r + 1e-3,
            "link {}: realtime {got} vs in-process {r}",
            i + 1
        );
    }
    assert_eq!(s.mode.as_deref(), Some("realtime"));
    // The simulated arm counts the ticks it ran, so a host pause of it (all three share
    // core 0) is no stale command; a safe stop here is a defect, not the host.
    assert!(s.safe_stop.is_none(), "{:?}", s.safe_stop);
    assert!(s.deadline_misses.is_some());
    let latency = s.latency_ns.as_ref().unwrap();
    for hop in [
        "driver_to_estimator",
        "estimator_to_controller",
        "controller_to_driver",
        "loop",
    ] {
        assert!(latency[hop].p50_ns > 0, "{hop}");
    }
    // The plots of Fig. 4-15 were written.
    let plots: Vec<_> = std::fs::read_dir(out.join("plots")).unwrap().collect();
    assert!(plots.len() >= 7);
}

#[test]
fn sigint_to_the_launcher_keeps_complete_logs_and_leaves_no_process() {
    let c = Case::new("sigint", 60.0);
    let out = c.dir.join("o");
    let domain = "sys_sigint";
    let child = launcher(
        &c.cfg,
        &out,
        &["--ndo", "on", "--domain", domain, "--no-plots"],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    // Let it run 1500 cycles of the 60 s scenario (counted in its log, not timed), then
    // Ctrl-C the launcher alone.
    let log = out.join("ndo_on/driver.csv");
    wait_rows(&log, 1500, Duration::from_secs(120));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .unwrap();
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
    // Every cycle the driver ran is in run.csv, with the estimator's columns filled in.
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
    let s = summary(&out, "ndo_on");
    assert!(
        s.warnings.iter().any(|w| w.contains("interrupted")),
        "{:?}",
        s.warnings
    );
}

#[test]
fn sigkilled_run_leftovers_are_cleaned_at_next_start() {
    let c = Case::new("sigkill", 30.0);
    let domain = "sys_sigkill";
    let logs = c.dir.join("k");
    std::fs::create_dir_all(&logs).unwrap();
    // Start the three services by hand and SIGKILL them all mid-run.
    let mut kids: Vec<Proc> = ["arm-estimator", "arm-controller", "arm-driver-sim"]
        .iter()
        .map(|name| Proc::start(name, &c.cfg, domain, &logs, &[]))
        .collect();
    // Mid-run: the loop runs (rows in the driver's log), so all three have their nodes and
    // ports. Counted, not timed.
    wait_rows(&logs.join("driver.csv"), 200, Duration::from_secs(60));
    for k in &mut kids {
        k.kill9();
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
    // The next run in the same domain starts, cleans up, logs it, and completes (the first
    // of its processes to start, the recorder, does the cleaning).
    let out = c.dir.join("o");
    launch_ok(
        &c.cfg,
        &out,
        &[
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
    let logs: String = ["recorder", "estimator", "controller", "driver"]
        .iter()
        .map(|n| std::fs::read_to_string(out.join(format!("ndo_on/{n}.log"))).unwrap())
        .collect();
    assert!(
        logs.contains("stale"),
        "the run log says that stale resources were removed:\n{logs}"
    );
    let run = arm_report::csv::read_run_csv(&out.join("ndo_on/run.csv")).unwrap();
    assert_eq!(run.records.len(), 2000);
}

#[test]
fn mismatched_contract_version_is_refused_with_a_clear_error() {
    let c = Case::new("contract", 5.0);
    let out = c.dir.join("o");
    // The driver stamps its samples with contract v99: the estimator must refuse them and the
    // launcher must stop the rest and show that error.
    let o = launch(
        &c.cfg,
        &out,
        &[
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
    for name in [
        "arm-driver-sim",
        "arm-estimator",
        "arm-controller",
        "arm-launch",
    ] {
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
}
