#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
//! The built `arm-design` binary: exit status for gains inside and outside the window, the
//! reason on stderr, `design.json` and the plot.

use std::path::Path;
use std::process::{Command, Output};

use arm_control::config::PAPER_TWO_LINK_TOML;
use arm_design::report::DesignReport;

fn run(args: &[&str], out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_arm-design"))
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

fn report(out: &Path) -> DesignReport {
    let text = std::fs::read_to_string(out.join("design.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// The paper scenario with the observer fed the NDO estimate, as a file in `dir`.
fn fed_scenario(dir: &Path) -> String {
    let toml =
        PAPER_TWO_LINK_TOML.replacen("\n[ndo]", "use_disturbance_estimate = true\n\n[ndo]", 1);
    assert_ne!(toml, PAPER_TWO_LINK_TOML, "the [ndo] section moved");
    let path = dir.join("fed.toml");
    std::fs::write(&path, toml).unwrap();
    path.display().to_string()
}

#[test]
fn the_configured_gain_inside_the_window_exits_0_with_a_parseable_design_json() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&["--no-plots", "--target-bandwidth", "5"], dir.path());
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("inside the window"), "{stdout}");
    let r = report(dir.path());
    assert_eq!(
        (r.scenario.as_str(), r.n_links, r.c),
        ("paper_two_link", 2, 10.0)
    );
    assert!(r.verdict.admissible && !r.c_from_command_line);
    assert!((r.window.lower_tight - 4.0).abs() < 1e-9);
    // Link 1's bandwidth at c = 10 is the slow NDO eigenvalue, ~0.62 rad/s.
    let bw = r.response.as_ref().unwrap().channels[0]
        .bandwidth_rad_s
        .unwrap();
    assert!((bw - 0.618).abs() < 0.01, "{bw}");
    assert_eq!(r.proposals.len(), 2);
    let p = r.proposals[0].proposal.as_ref().unwrap();
    assert!(p.achieved_rad_s >= 5.0 && p.c > 10.0);
    assert!(!dir.path().join("ndo_response.png").exists());
}

#[test]
fn a_gain_below_the_lower_end_exits_2_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&["--no-plots", "--c", "3.99"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("refused") && stderr.contains("tight lower bound"),
        "{stderr}"
    );
    let r = report(dir.path());
    assert!(!r.verdict.admissible && r.c_from_command_line && r.c == 3.99);
}

#[test]
fn a_gain_above_the_loops_upper_end_exits_2_and_inside_exits_0() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = fed_scenario(dir.path());
    // With f̂ fed to the observer the loop's limit is c ≈ 324 (set by the set point; no posture
    // on the path from (1.5, 1.5) is worse).
    let o = run(&["--config", &cfg, "--no-plots", "--c", "340"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("stability limit"), "{stderr}");
    let r = report(dir.path());
    let upper = r.window.upper.unwrap();
    assert!((upper - 324.3).abs() < 0.5, "{upper}");
    assert!(r.use_disturbance_estimate && !r.verdict.admissible);
    // An unstable loop still gets a report, without a loop response.
    assert!(r.response.is_none());
    let o = run(&["--config", &cfg, "--no-plots", "--c", "300"], dir.path());
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let sp = ["--config", &cfg, "--no-plots", "--postures", "set-point"];
    let o = run(&[&sp[..], &["--c", "340"]].concat(), dir.path());
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn the_plot_is_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&["--postures", "set-point"], dir.path());
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let png = std::fs::read(dir.path().join("ndo_response.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(png.len() > 20_000, "{} bytes", png.len());
}

#[test]
fn a_missing_config_is_an_error_not_a_verdict() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&["--config", "/nonexistent/x.toml"], dir.path());
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot read config"));
}
