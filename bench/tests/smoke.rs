//! Smoke tests of the benchmark harness on the already-built debug binaries: `arm-bench run`
//! for a few hundred cycles (one strategy, one placement, two rates), then the JSON it wrote
//! must parse and carry the keys the benchmark issue requires, and its Markdown must be one
//! table; `arm-bench ab` with both sides the same folder, one short pair. Never asserts on
//! latency.

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;

const RUN_KEYS: [&str; 14] = [
    "name",
    "strategy",
    "placement",
    "rate_hz",
    "n_links",
    "cycles",
    "p50_ns",
    "p90_ns",
    "p99_ns",
    "p999_ns",
    "p9999_ns",
    "max_ns",
    "deadline_miss_ratio",
    "cpu_pct",
];

const NAMES: [&str; 11] = [
    "loop",
    "futex_floor",
    "iceoryx2_ring",
    "iceoryx2_pingpong",
    "uds_ring",
    "in_process",
    "host_jitter",
    "loop_paired",
    "uds_ring_paired",
    "loop_alone",
    "loop_watched",
];

#[test]
fn bench_run_writes_json_with_the_required_keys() {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_arm-bench"));
    let bin_dir = exe.parent().expect("bin dir");
    for b in [
        "arm-launch",
        "arm-driver-sim",
        "arm-estimator",
        "arm-controller",
    ] {
        assert!(
            bin_dir.join(b).exists(),
            "{} missing: build the binaries first (`cargo build --workspace --bins`, as scripts/test.sh does)",
            bin_dir.join(b).display()
        );
    }
    let dir = arm_testkit::tmp("arm-bench", "smoke");
    let out = dir.join("latest.json");
    let domain = format!("bsmk{}", std::process::id());
    let mut child = Command::new(&exe)
        .args([
            "run",
            "--cycles",
            "300",
            "--long-cycles",
            "1000",
            "--default-factor",
            "1",
            "--compute-cycles",
            "3000",
            "--strategies",
            "event",
            "--placements",
            "same-core",
            "--rates",
            "1000,10000",
            "--links",
            "2",
            // One short pair of each alternating step (side by side, watched).
            "--pairs",
            "1",
            "--pair-cycles",
            "300",
            "--domain",
            &domain,
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(std::fs::File::create(dir.join("stdout.md")).unwrap())
        .stderr(std::fs::File::create(dir.join("stderr.log")).unwrap())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(150) {
            let _ = child.kill();
            panic!(
                "arm-bench run did not finish in 150 s: {}",
                std::fs::read_to_string(dir.join("stderr.log")).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let stderr = std::fs::read_to_string(dir.join("stderr.log")).unwrap_or_default();
    assert!(status.success(), "arm-bench run failed: {stderr}");
    check_report(&out, &stderr);
    let printed = std::fs::read_to_string(dir.join("stdout.md")).unwrap();
    assert!(
        printed.contains("| entry | strategy |"),
        "Markdown not printed on stdout"
    );
}

/// The JSON at `out` carries the machine, every entry's keys, every kind of entry with
/// figures, the default loop at 10 kHz with its ring and floor ratios, and its Markdown table.
fn check_report(out: &std::path::Path, stderr: &str) {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(out).expect("the report"))
        .unwrap_or_else(|e| panic!("{} is not JSON: {e}", out.display()));
    for k in ["cpu_model", "cores", "kernel", "build_profile"] {
        assert!(
            !v["machine"][k].is_null(),
            "machine.{k} missing: {}",
            v["machine"]
        );
    }
    let runs = v["runs"].as_array().expect("runs is a list");
    for r in runs {
        for k in RUN_KEYS {
            assert!(r.get(k).is_some(), "run {} lacks {k}", r["name"]);
        }
        assert!(r["default"].is_boolean(), "run {} lacks default", r["name"]);
    }
    for name in NAMES {
        let found: Vec<&Value> = runs.iter().filter(|r| r["name"] == name).collect();
        assert!(!found.is_empty(), "no {name} entry:\n{stderr}");
        assert!(
            found
                .iter()
                .any(|r| r["p50_ns"].is_u64() && r["cycles"].as_u64() > Some(0)),
            "{name} measured nothing: {found:?}"
        );
    }
    assert!(
        runs.iter()
            .any(|r| r["name"] == "loop" && r["default"] == true && r["rate_hz"] == 10000.0),
        "no default loop entry at 10 kHz"
    );
    let looped = runs
        .iter()
        .find(|r| r["name"] == "loop" && r["default"] == true)
        .expect("a default loop entry");
    assert!(
        looped["ratio_to"]["iceoryx2_ring"]["p50"].is_number(),
        "loop/ring ratio missing: {looped}"
    );
    let at_1k = runs
        .iter()
        .find(|r| r["name"] == "loop" && r["placement"] == "same-core" && r["rate_hz"] == 1000.0)
        .expect("a loop entry on core 0 at 1 kHz");
    assert!(
        at_1k["ratio_to"]["futex_floor"]["p50"].is_number(),
        "loop/futex floor ratio missing: {at_1k}"
    );
    assert!(v.get("goals").is_none(), "no goal prose any more");
    let md = std::fs::read_to_string(out.with_extension("md")).expect("Markdown next to the JSON");
    assert_eq!(
        md.lines().filter(|l| l.starts_with("|---")).count(),
        1,
        "one table: {md}"
    );
    let rows = md.lines().filter(|l| l.starts_with("| ")).count();
    assert_eq!(rows, runs.len() + 1, "a row per entry: {md}");
    assert!(md.contains("| loop **default** |"), "{md}");
    assert!(md.contains("| loop_watched **default** #0 |"), "{md}");
    let watched = runs
        .iter()
        .find(|r| r["name"] == "loop_watched")
        .expect("a watched loop entry");
    assert_eq!(watched["pair"], 0);
    assert_eq!(watched["extra"]["recorder"], true, "{watched}");
}

#[test]
fn ab_runs_both_sides_in_pairs_and_writes_one_table() {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_arm-bench"));
    let bin_dir = exe.parent().expect("bin dir").to_path_buf();
    let dir = arm_testkit::tmp("arm-bench", "ab");
    let out = dir.join("ab.json");
    let domain = format!("babt{}", std::process::id());
    let bin = bin_dir.display().to_string();
    let mut child = Command::new(&exe)
        .args([
            "ab", "--a", &bin, "--b", &bin, "--cycles", "300", "--pairs", "2",
        ])
        .args(["--domain", &domain, "--out", out.to_str().unwrap()])
        .stdout(std::fs::File::create(dir.join("stdout.md")).unwrap())
        .stderr(std::fs::File::create(dir.join("stderr.log")).unwrap())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("arm-bench ab did not finish in 120 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let stderr = std::fs::read_to_string(dir.join("stderr.log")).unwrap_or_default();
    assert!(status.success(), "arm-bench ab failed: {stderr}");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("the report")).expect("JSON");
    let runs = v["runs"].as_array().expect("runs is a list");
    let sides: Vec<(String, u64)> = runs
        .iter()
        .filter(|r| r["name"] == "ab_a" || r["name"] == "ab_b")
        .map(|r| {
            (
                r["name"].as_str().unwrap().to_owned(),
                r["pair"].as_u64().unwrap(),
            )
        })
        .collect();
    let order = [("ab_a", 0), ("ab_b", 0), ("ab_b", 1), ("ab_a", 1)];
    assert_eq!(
        sides,
        order.map(|(n, p)| (n.to_owned(), p)).to_vec(),
        "pairs alternate which side runs first:\n{stderr}"
    );
    assert!(
        runs.iter().any(|r| r["name"] == "host_jitter"),
        "host jitter of the same run"
    );
    for side in ["a", "b", "b_minus_a"] {
        assert_eq!(v["ab"][side]["runs"], 2, "{}", v["ab"]);
        assert!(v["ab"][side]["p50_ns"].is_number(), "{}", v["ab"]);
    }
    let md = std::fs::read_to_string(out.with_extension("md")).expect("Markdown next to the JSON");
    assert_eq!(
        md.lines().filter(|l| l.starts_with("|---")).count(),
        1,
        "{md}"
    );
    assert!(
        md.contains("| **b − a, median of per-pair differences** |"),
        "{md}"
    );
}
