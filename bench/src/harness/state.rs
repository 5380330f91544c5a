//! The harness's state: the arguments, the binaries, the work folder and the report so far;
//! numbered run folders, and how each entry is recorded and written out.

use std::path::{Path, PathBuf};
use std::process::Child;

use anyhow::{bail, Context, Result};

use super::args::RunArgs;
use super::host;
use super::procs;
use super::settings::{self, strategy_name, LauncherDefault};
use crate::report;
use crate::run::{names, Report, Run};
use crate::topology;

/// The harness state.
pub(super) struct Harness {
    pub(super) args: RunArgs,
    pub(super) bin_dir: PathBuf,
    pub(super) me: PathBuf,
    pub(super) work: PathBuf,
    pub(super) report: Report,
    /// Number of the last run folder.
    pub(super) idx: usize,
    /// The launcher's defaults.
    pub(super) default: LauncherDefault,
    pub(super) long_cycles: u64,
    pub(super) failures: usize,
    /// Set while the side-by-side step runs: the pair its runs belong to.
    pub(super) pairing: Option<u32>,
    /// Set while the A/B step runs a side: `a` or `b`.
    pub(super) ab_side: Option<&'static str>,
    /// The scenario file the launcher-default runs get (`None`: the launcher's built-in one).
    pub(super) config: Option<PathBuf>,
}

impl Harness {
    /// Checks the arguments and the binaries, creates the work folder and the report's
    /// machine, settings and launcher-default blocks.
    pub(super) fn new(args: RunArgs) -> Result<Self> {
        let me = std::env::current_exe().context("locating arm-bench")?;
        let bin_dir = match &args.bin_dir {
            Some(d) => d.clone(),
            None => me
                .parent()
                .map(Path::to_path_buf)
                .context("locating the binaries")?,
        };
        check_binaries(&bin_dir)?;
        if args.rates.is_empty() || args.strategies.is_empty() || args.placements.is_empty() {
            bail!("--rates, --strategies and --placements need at least one value each");
        }
        let work = bin_dir
            .parent()
            .unwrap_or(&bin_dir)
            .join("bench-work")
            .join(format!("{}-{}", args.domain, std::process::id()));
        std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
        let default = LauncherDefault::of_launcher();
        let long_cycles = args.long_cycles.unwrap_or(50 * args.cycles);
        let mut report = Report {
            machine: host::machine(&bin_dir),
            settings: settings::settings(&args, long_cycles),
            ..Report::default()
        };
        for (k, v) in [
            ("strategy", strategy_name(default.wait)),
            ("placement", default.placement.as_str().to_owned()),
            ("rt_priority", default.rt_priority.to_string()),
        ] {
            report.launcher_default.insert(k.into(), v);
        }
        let h = Self {
            report,
            args,
            bin_dir,
            me,
            work,
            idx: 0,
            default,
            long_cycles,
            failures: 0,
            pairing: None,
            ab_side: None,
            config: None,
        };
        h.announce();
        Ok(h)
    }

    /// Says what runs where, and warns when the machine is busy at the start.
    pub(super) fn announce(&self) {
        eprintln!(
            "arm-bench: {} / {} cycles (sweep / longest run), launcher default {} + {}, binaries {} ({}), work {}",
            self.args.cycles,
            self.long_cycles,
            self.report.launcher_default["strategy"],
            self.report.launcher_default["placement"],
            self.bin_dir.display(),
            self.report.machine.build_profile,
            self.work.display()
        );
        let load1: f64 = self
            .report
            .machine
            .load_avg_start
            .split_whitespace()
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0);
        if load1 > 0.5 {
            eprintln!("arm-bench: warning: load average {load1:.2} at the start: other work on the machine distorts the figures (compare host_jitter)");
        }
    }

    pub(super) fn rate0(&self) -> f64 {
        self.args.rates[0]
    }

    pub(super) fn max_rate(&self) -> f64 {
        self.args.rates.iter().copied().fold(f64::MIN, f64::max)
    }

    /// A new numbered run folder `NNN-kind` under the work folder.
    pub(super) fn next_dir(&mut self, kind: &str) -> Result<PathBuf> {
        self.idx += 1;
        let d = self.work.join(format!("{:03}-{kind}", self.idx));
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        Ok(d)
    }

    /// Adds an entry, prints its line, tidies its folder and writes the report so far.
    pub(super) fn push(&mut self, mut run: Run, dir: &Path, ok: bool) -> Result<()> {
        if let Some(side) = self.ab_side {
            run.name = names::ab_side(side).to_owned();
            run.pair = self.pairing;
            run.extra
                .insert("bin_dir".into(), self.bin_dir.display().to_string().into());
            if let Some(c) = &self.config {
                run.extra
                    .insert("config".into(), c.display().to_string().into());
            }
        } else if let Some(i) = self.pairing {
            run.name = names::paired(&run.name).to_owned();
            run.pair = Some(i);
        }
        eprintln!("[{:>3}] {}", self.idx, report::one_line(&run));
        if ok && !self.args.keep_work {
            let _ = std::fs::remove_dir_all(dir);
        } else {
            if !ok {
                self.failures += 1;
                eprintln!("      (logs kept in {})", dir.display());
            }
            procs::remove_csvs(dir);
        }
        self.report.runs.push(run);
        self.write(false)
    }

    /// Writes the report so far (`<out>.tmp`) or the final one.
    pub(super) fn write(&self, last: bool) -> Result<()> {
        let out = &self.args.out;
        if let Some(d) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        let text = serde_json::to_string_pretty(&self.report)?;
        if last {
            std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
            let md = out.with_extension("md");
            std::fs::write(&md, report::markdown(&self.report))
                .with_context(|| format!("writing {}", md.display()))?;
            let _ = std::fs::remove_file(procs::tmp_path(out));
        } else {
            std::fs::write(procs::tmp_path(out), text)?;
        }
        Ok(())
    }

    /// Removes the work folder after a run where everything went well (unless
    /// `--keep-work`); otherwise says where it is.
    pub(super) fn tidy(&self) {
        if self.failures == 0 && !self.args.keep_work {
            let _ = std::fs::remove_dir_all(&self.work);
        } else {
            eprintln!("arm-bench: run folders kept in {}", self.work.display());
        }
    }

    /// Starts `arm-bench args` (a role of this binary) with its output in `log`.
    pub(super) fn spawn_self(&self, args: &[String], log: &Path) -> Result<Child> {
        procs::spawn(&self.me, args, log)
    }
}

/// Fails unless `dir` holds the launcher (which starts the loop's processes from its own
/// folder, so a build folder of any commit brings its own).
pub(super) fn check_binaries(dir: &Path) -> Result<()> {
    let p = dir.join(topology::LAUNCHER);
    if !p.exists() {
        bail!(
            "{} not found: build the workspace's binaries first (scripts/bench.sh does)",
            p.display()
        );
    }
    Ok(())
}
