//! `arm-bench ab`: a like-for-like before/after check. The launcher's default loop (1 kHz,
//! its own default wait strategy and placement, real time) runs from two folders of
//! binaries in `--pairs` pairs in one run, the order alternating (A B, B A, A B, ...) so that
//! a host that drifts over minutes does not favour one side; the host jitter is measured in
//! the same run. Each side's `arm-launch` starts the loop's processes from its own folder
//! and runs its own built-in paper scenario, or the scenario file `--config-a` / `--config-b`
//! gives it (the same build with two scenarios: the loop with a trajectory running against
//! regulation, say).
//! Writes the JSON report (entries `ab_a`, `ab_b`, their medians and the median of the
//! per-pair differences in `ab`) and one Markdown table next to it.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use clap::Parser;
use serde_json::json;

use super::args::RunArgs;
use super::closed_loop::LoopRun;
use super::host;
use super::state::{check_binaries, Harness};
use crate::report::{pct, rate_s, us};
use crate::run::{names, AbFigures, AbSummary, Report, Run};
use crate::topology::{Placement, DEFAULT_RATE_HZ};

/// Arguments of `arm-bench ab`.
#[derive(Debug, Clone, clap::Args)]
pub struct AbArgs {
    /// Folder with side A's binaries (arm-launch and what it starts), e.g. an older commit's
    /// target/release copied aside.
    #[arg(long)]
    pub a: PathBuf,
    /// Folder with side B's binaries.
    #[arg(long)]
    pub b: PathBuf,
    /// Cycles of each run, at most the built-in paper scenario's length (each build runs its
    /// own built-in scenario, so that an older build is not handed a file it cannot read).
    #[arg(long, default_value_t = 10_000)]
    pub cycles: u64,
    /// Side A's scenario file (default: its built-in paper scenario).
    #[arg(long, value_name = "FILE")]
    pub config_a: Option<PathBuf>,
    /// Side B's scenario file.
    #[arg(long, value_name = "FILE")]
    pub config_b: Option<PathBuf>,
    /// Pairs: each runs A and B once.
    #[arg(long, default_value_t = 5)]
    pub pairs: u32,
    /// Output JSON; the Markdown table goes next to it with extension .md.
    #[arg(long, default_value = "bench/results/ab.json")]
    pub out: PathBuf,
    /// iceoryx2 domain of the runs.
    #[arg(long, default_value = "armbench", value_parser = arm_ipc::parse_domain)]
    pub domain: String,
    /// Keep every run's folder (logs, CSVs) under the work folder.
    #[arg(long)]
    pub keep_work: bool,
}

/// `arm-bench run`'s arguments for the harness of an A/B run (its defaults otherwise).
fn run_args(a: &AbArgs) -> Result<RunArgs> {
    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        run: RunArgs,
    }
    let mut argv: Vec<String> = [
        "arm-bench-ab",
        "--cycles",
        &a.cycles.to_string(),
        "--out",
        &a.out.display().to_string(),
        "--domain",
        &a.domain,
        "--bin-dir",
        &a.a.display().to_string(),
        "--rates",
        &DEFAULT_RATE_HZ.to_string(),
    ]
    .map(String::from)
    .to_vec();
    if a.keep_work {
        argv.push("--keep-work".into());
    }
    Ok(Wrap::try_parse_from(argv)
        .context("the A/B run's settings")?
        .run)
}

/// A scenario file as the table names it: its `name` (a temporary copy has no telling path).
fn scenario_label(path: &str) -> String {
    match Scenario::from_file(Path::new(path)) {
        Ok(s) => {
            let motion = if s.motion.as_ref().is_some_and(|m| !m.goals.is_empty()) {
                "with its [motion] goals"
            } else {
                "regulating"
            };
            format!("scenario {} {motion}", s.name)
        }
        Err(_) => format!("scenario {path}"),
    }
}

/// Runs the A/B comparison and writes its report.
pub fn run_ab(args: AbArgs) -> Result<()> {
    check_binaries(&args.a)?;
    check_binaries(&args.b)?;
    let mut longest = u64::MAX;
    for cfg in [&args.config_a, &args.config_b] {
        let s = match cfg {
            Some(p) => Scenario::from_file(p).with_context(|| format!("{}", p.display()))?,
            None => Scenario::paper_two_link(),
        };
        longest = longest.min(s.cycles());
    }
    if args.cycles == 0 || args.cycles > longest {
        bail!(
            "--cycles {}: 1 to {longest}, the shorter scenario's length",
            args.cycles
        );
    }
    let t0 = Instant::now();
    let steal0 = host::read_steal();
    let mut h = Harness::new(run_args(&args)?)?;
    h.report.settings = settings(&args);
    h.jitter((args.cycles as f64 / 1000.0).max(0.5))?;
    let (wait, placement) = h
        .default
        .config()
        .unwrap_or((h.default.wait, Placement::SameCore));
    for i in 0..args.pairs {
        let order = if i % 2 == 0 { ["a", "b"] } else { ["b", "a"] };
        for side in order {
            h.bin_dir = if side == "a" { &args.a } else { &args.b }.clone();
            h.config = if side == "a" {
                &args.config_a
            } else {
                &args.config_b
            }
            .clone();
            h.pairing = Some(i);
            h.ab_side = Some(side);
            let done = h.closed_loop(LoopRun {
                wait,
                placement,
                rate: DEFAULT_RATE_HZ,
                n: 2,
                cycles: args.cycles,
                lockstep: false,
                watched: None,
                launcher_defaults: true,
            });
            h.ab_side = None;
            h.pairing = None;
            done?;
        }
    }
    h.report.machine.load_avg_end = host::read_loadavg();
    h.report.machine.host_steal_pct = host::steal_pct(steal0, host::read_steal());
    h.report.total_wall_s = t0.elapsed().as_secs_f64();
    let side = |dir: &Path, cfg: &Option<PathBuf>| match cfg {
        Some(c) => PathBuf::from(format!(
            "{}, {}",
            dir.display(),
            scenario_label(&c.display().to_string())
        )),
        None => dir.to_path_buf(),
    };
    h.report.ab = Some(summary(
        &h.report.runs,
        &side(&args.a, &args.config_a),
        &side(&args.b, &args.config_b),
    ));
    let md = write(&h.report, &args.out)?;
    h.tidy();
    println!("{md}");
    Ok(())
}

/// The report's `settings` of an A/B run.
fn settings(a: &AbArgs) -> serde_json::Map<String, serde_json::Value> {
    let v = json!({
        "mode": "ab",
        "a": a.a.display().to_string(),
        "b": a.b.display().to_string(),
        "config_a": a.config_a.as_ref().map(|p| p.display().to_string()),
        "config_b": a.config_b.as_ref().map(|p| p.display().to_string()),
        "cycles": a.cycles,
        "pairs": a.pairs,
        "rate_hz": DEFAULT_RATE_HZ,
        "domain": a.domain,
        "order": "pair i runs A then B for even i, B then A for odd i",
        "what": "arm-launch of each folder with its own defaults (built-in paper scenario unless config_a / config_b, wait strategy, placement, real-time priorities), --mode realtime --ndo on --no-record --cycles N",
    });
    match v {
        serde_json::Value::Object(m) => m,
        _ => serde_json::Map::new(),
    }
}

/// The median of `v` (mean of the middle two for an even count); `None` if empty.
fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

/// The figures of one run, in [`AbFigures`] order (p50, p99, p99.99, max, misses, CPU).
fn figures(r: &Run) -> [Option<f64>; 6] {
    let f = |v: Option<u64>| v.map(|x| x as f64);
    [
        f(r.p50_ns),
        f(r.p99_ns),
        f(r.p9999_ns),
        f(r.max_ns),
        f(r.deadline_misses),
        r.cpu_pct,
    ]
}

/// Medians, figure by figure, of `rows` (each in [`figures`] order).
fn medians(rows: &[[Option<f64>; 6]]) -> AbFigures {
    let m = |i: usize| median(rows.iter().filter_map(|r| r[i]).collect());
    AbFigures {
        runs: rows.len(),
        p50_ns: m(0),
        p99_ns: m(1),
        p9999_ns: m(2),
        max_ns: m(3),
        deadline_misses: m(4),
        cpu_pct: m(5),
    }
}

/// Both sides' medians and the median of the per-pair differences B − A, over the runs
/// that finished (a timed-out run and its pair are left out of the differences).
fn summary(runs: &[Run], a_dir: &Path, b_dir: &Path) -> AbSummary {
    let usable = |name: &str| -> Vec<&Run> {
        runs.iter()
            .filter(|r| r.name == name && !r.timed_out && r.p50_ns.is_some())
            .collect()
    };
    let (a, b) = (usable(names::AB_A), usable(names::AB_B));
    let diffs: Vec<[Option<f64>; 6]> = a
        .iter()
        .filter_map(|ra| {
            let rb = b.iter().find(|rb| rb.pair == ra.pair)?;
            let (fa, fb) = (figures(ra), figures(rb));
            Some(std::array::from_fn(|i| Some(fb[i]? - fa[i]?)))
        })
        .collect();
    let side = |v: &[&Run]| medians(&v.iter().map(|r| figures(r)).collect::<Vec<_>>());
    AbSummary {
        a_dir: a_dir.display().to_string(),
        b_dir: b_dir.display().to_string(),
        a: side(&a),
        b: side(&b),
        b_minus_a: medians(&diffs),
    }
}

/// µs of a (possibly negative, for differences) ns figure.
fn us_f(v: Option<f64>, signed: bool) -> String {
    match v {
        None => "–".into(),
        Some(v) if signed => format!("{:+.1}", v / 1000.0),
        Some(v) => format!("{:.1}", v / 1000.0),
    }
}

/// The A/B table: every run, both sides' medians, the median of the per-pair differences
/// and the host jitter of the same run.
pub fn markdown(rep: &Report) -> String {
    let mut s = format!(
        "# arm-bench ab\n\nThe launcher's default loop at {}, each folder's own defaults, alternating pairs; latencies in µs; misses: deadline misses per run (host jitter: gaps of at least one period); CPU in % of one core. {} kernel {}.\n\n",
        rate_s(Some(DEFAULT_RATE_HZ)),
        rep.machine.cpu_model,
        rep.machine.kernel
    );
    s.push_str("| row | binaries | runs | p50 | p99 | p99.99 | max | misses | CPU % |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|\n");
    for r in &rep.runs {
        let mut dir = r
            .extra
            .get("bin_dir")
            .and_then(|d| d.as_str())
            .unwrap_or("")
            .to_owned();
        if let Some(c) = r.extra.get("config").and_then(|c| c.as_str()) {
            dir = format!("{dir}, {}", scenario_label(c));
        }
        let row = match r.name.as_str() {
            names::AB_A | names::AB_B => format!("{} #{}", &r.name[3..], r.pair.unwrap_or(0)),
            names::HOST_JITTER => "host jitter".into(),
            _ => continue,
        };
        let t = if r.timed_out { " (timed out)" } else { "" };
        let _ = writeln!(
            s,
            "| {row}{t} | {dir} | 1 | {} | {} | {} | {} | {} | {} |",
            us(r.p50_ns),
            us(r.p99_ns),
            us(r.p9999_ns),
            us(r.max_ns),
            r.deadline_misses.map_or("–".into(), |m| m.to_string()),
            pct(r.cpu_pct)
        );
    }
    if let Some(ab) = &rep.ab {
        for (row, dir, f, signed) in [
            ("a, median", ab.a_dir.as_str(), &ab.a, false),
            ("b, median", ab.b_dir.as_str(), &ab.b, false),
            (
                "b − a, median of per-pair differences",
                "",
                &ab.b_minus_a,
                true,
            ),
        ] {
            let misses = f.deadline_misses.map_or("–".into(), |m| {
                if signed {
                    format!("{m:+}")
                } else {
                    format!("{m}")
                }
            });
            let cpu = f.cpu_pct.map_or("–".into(), |c| {
                if signed {
                    format!("{c:+.1}")
                } else {
                    format!("{c:.1}")
                }
            });
            let _ = writeln!(
                s,
                "| **{row}** | {dir} | {} | {} | {} | {} | {} | {misses} | {cpu} |",
                f.runs,
                us_f(f.p50_ns, signed),
                us_f(f.p99_ns, signed),
                us_f(f.p9999_ns, signed),
                us_f(f.max_ns, signed),
            );
        }
    }
    s
}

/// Writes the report and its table; the table.
fn write(rep: &Report, out: &Path) -> Result<String> {
    if let Some(d) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    std::fs::write(out, serde_json::to_string_pretty(rep)?)
        .with_context(|| format!("writing {}", out.display()))?;
    let md = markdown(rep);
    let md_path = out.with_extension("md");
    std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    let _ = std::fs::remove_file(super::procs::tmp_path(out));
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn side(name: &str, pair: u32, p50_us: u64, misses: u64) -> Run {
        let mut r = Run::new(name, "futex", "same-core", "realtime");
        r.pair = Some(pair);
        r.p50_ns = Some(p50_us * 1000);
        r.p99_ns = Some(p50_us * 2000);
        r.deadline_misses = Some(misses);
        r.cpu_pct = Some(10.0);
        r
    }

    #[test]
    fn the_summary_takes_medians_and_per_pair_differences() {
        let runs = vec![
            side(names::AB_A, 0, 30, 0),
            side(names::AB_B, 0, 27, 1),
            side(names::AB_B, 1, 40, 0),
            side(names::AB_A, 1, 36, 0),
            side(names::AB_A, 2, 20, 2),
            side(names::AB_B, 2, 21, 2),
        ];
        let s = summary(&runs, Path::new("old"), Path::new("new"));
        assert_eq!(s.a.p50_ns, Some(30_000.0));
        assert_eq!(s.b.p50_ns, Some(27_000.0));
        // Differences -3, +4, +1 µs: median +1 µs, not the difference of the medians.
        assert_eq!(s.b_minus_a.p50_ns, Some(1000.0));
        assert_eq!(s.b_minus_a.deadline_misses, Some(0.0));
        assert_eq!(s.b_minus_a.runs, 3);
        let rep = Report {
            runs,
            ab: Some(s),
            ..Report::default()
        };
        let md = markdown(&rep);
        assert!(
            md.contains("| **b − a, median of per-pair differences** |  | 3 | +1.0 |"),
            "{md}"
        );
        assert!(md.contains("| a #1 |"), "{md}");
        assert_eq!(
            md.lines().filter(|l| l.starts_with("|---")).count(),
            1,
            "one table"
        );
        assert_eq!(median(vec![4.0, 1.0]), Some(2.5));
        assert_eq!(median(Vec::new()), None);
    }
}
