//! `arm-bench run`: the benchmark harness. Runs the real stack through `arm-launch` and the
//! baselines as separate `arm-bench` role processes, one configuration after the other on
//! one iceoryx2 domain, and writes the JSON report and its Markdown table. `arm-bench ab`
//! (`ab`) runs the default loop from two folders of binaries in alternating pairs.
//!
//! Plan (N = `--cycles`, the sweep length):
//! 1. host-jitter meter on every core for N periods of 1 kHz;
//! 2. in-process compute for each n (10 N cycles);
//! 3. at 1 kHz, n = 2: every wait strategy × placement, the closed loop then the bare
//!    iceoryx2 ring of the same configuration (N cycles; the launcher's default gets
//!    `--default-factor` × N);
//! 4. the default configuration at the other rates (`--default-factor` × N; the highest rate
//!    gets `--long-cycles`, 1,000,000 by default), each followed by its ring (N cycles);
//! 5. the lowest-median configuration of step 3 (the low-latency option) at the other rates;
//! 6. the UDS ring at 1 kHz in each placement; then side by side, `--pairs` alternating
//!    runs of the default loop and the UDS ring on core 0 (`--pair-cycles` each);
//!    `--pairs` alternating runs of the default loop on core 0 without and with its
//!    onlookers (the recorder and `arm-top`, which needs tmux); the iceoryx2 ping-pong for
//!    each strategy, on one core and on two;
//! 7. the default configuration for n ≠ 2 (scaling);
//! 8. lockstep through the three processes for each strategy but busy (two spinners always
//!    share a core) on one and two cores, and the in-process simulator;
//! 9. the futex floor ([`crate::floor`]): three processes on core 0 at 1 kHz (N cycles),
//!    woken by one futex word per hop (skipped with `--no-floor`). The other wake variants
//!    are an experiment of their own (`experiments/wake-floor`).
//!
//! Ring and UDS stages get the launcher's SCHED_FIFO steps in paced runs
//! ([`crate::topology::stage_rt`]); unpaced runs use ordinary scheduling. "The default
//! configuration" is the launcher's own ([`arm_ipc::launch`]).
//!
//! The parts: `args` (the command line), `state` (the harness's state, run folders, entries),
//! `settings` (the launcher's defaults, the report's settings), `host` (machine and steal),
//! `procs` (child processes, their logs and typed result files), `roles` (the role
//! processes' arguments and results), `closed_loop` (arm-launch runs), `baseline` (the IPC
//! rings), `floor` (step 9), `measure` (the single-process measurements) and `ab` (the A/B
//! mode); this file holds the plan.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use arm_ipc::WaitStrategy;

use crate::report;
use crate::run::{names, Report, Run};
use crate::topology::{Placement, DEFAULT_RATE_HZ};

mod ab;
mod args;
mod baseline;
mod closed_loop;
mod floor;
pub mod host;
mod measure;
pub mod procs;
pub mod roles;
mod settings;
mod state;

pub use ab::{run_ab, AbArgs};
pub use args::RunArgs;
use closed_loop::LoopRun;
use settings::strategy_from_name;
pub use settings::strategy_name;
use state::Harness;

/// Runs the benchmark and writes the report.
pub fn run_harness(args: RunArgs) -> Result<()> {
    let t0 = Instant::now();
    let steal0 = host::read_steal();
    let mut h = Harness::new(args)?;
    h.plan()?;
    h.report.machine.load_avg_end = host::read_loadavg();
    h.report.machine.host_steal_pct = host::steal_pct(steal0, host::read_steal());
    h.report.total_wall_s = t0.elapsed().as_secs_f64();
    report::finish(&mut h.report);
    h.write(true)?;
    h.tidy();
    println!("{}", report::markdown(&h.report));
    eprintln!(
        "arm-bench: {} entries in {:.0} s → {} (+ .md)",
        h.report.runs.len(),
        h.report.total_wall_s,
        h.args.out.display()
    );
    Ok(())
}

/// Arguments of `arm-bench render`.
#[derive(Debug, Clone, clap::Args)]
pub struct RenderArgs {
    /// A report written by `arm-bench run`.
    #[arg(long, default_value = "bench/results/latest.json")]
    pub json: PathBuf,
}

/// Recomputes the ratios of an existing report, rewrites it and its Markdown table, and
/// prints the table.
pub fn render(args: &RenderArgs) -> Result<()> {
    let text = std::fs::read_to_string(&args.json)
        .with_context(|| format!("reading {}", args.json.display()))?;
    let mut rep: Report = serde_json::from_str(&text).context("parsing the report")?;
    report::finish(&mut rep);
    std::fs::write(&args.json, serde_json::to_string_pretty(&rep)?)?;
    let md = report::markdown(&rep);
    std::fs::write(args.json.with_extension("md"), &md)?;
    println!("{md}");
    Ok(())
}

impl Harness {
    /// The whole plan (see the module's docs).
    fn plan(&mut self) -> Result<()> {
        let n_cycles = self.args.cycles;
        // 0. where allocations come from.
        self.alloc_probe()?;
        // 1. host jitter.
        self.jitter((n_cycles as f64 / 1000.0).max(0.5))?;
        // 2. in-process compute.
        let cc = self.args.compute_cycles.unwrap_or(10 * n_cycles).max(100);
        for n in self.args.links.clone() {
            self.in_process(n, cc)?;
        }
        // 3.-5. the loop: sweep, rates, low-latency option.
        self.plan_sweep()?;
        self.plan_rates()?;
        // 6. UDS ring and ping-pong.
        for p in self.args.placements.clone() {
            self.uds(p, self.rate0(), n_cycles)?;
        }
        self.side_by_side()?;
        self.onlookers()?;
        for p in self.pair_placements() {
            for s in self.args.strategies.clone() {
                self.pingpong(s, p, n_cycles)?;
            }
        }
        // 7. scaling.
        if let Some((s, p)) = self.default.config() {
            for n in self.args.links.clone().into_iter().filter(|&n| n != 2) {
                self.closed_loop(LoopRun {
                    wait: s,
                    placement: p,
                    rate: self.rate0(),
                    n,
                    cycles: n_cycles,
                    lockstep: false,
                    watched: None,
                    launcher_defaults: false,
                })?;
            }
        }
        // 8. lockstep and the in-process simulator.
        let lockstep_cycles = n_cycles.max(1000);
        self.plan_lockstep(lockstep_cycles)?;
        self.sim(lockstep_cycles)?;
        // 9. the futex floor.
        if !self.args.no_floor {
            self.futex_floor(n_cycles)?;
        }
        Ok(())
    }

    /// The default loop and the UDS ring on core 0 at 1 kHz, in `--pairs` alternating runs
    /// of `--pair-cycles` each. This host's speed drifts over minutes (the same build's
    /// medians move by ±30 % between runs), so two long runs one after the other compare
    /// two different hosts; pairs interleaved like this compare like for like, and their
    /// spread shows how far one pair can be trusted.
    fn side_by_side(&mut self) -> Result<()> {
        let (s, _) = self
            .default
            .config()
            .unwrap_or((WaitStrategy::Futex, Placement::SameCore));
        let cycles = self.args.pair_cycles;
        for i in 0..self.args.pairs {
            self.pairing = Some(i);
            let done = self
                .loop_at(s, Placement::SameCore, DEFAULT_RATE_HZ, cycles)
                .and_then(|()| self.uds(Placement::SameCore, DEFAULT_RATE_HZ, cycles));
            self.pairing = None;
            done?;
        }
        Ok(())
    }

    /// The default loop on core 0 at 1 kHz without and with its onlookers (the recorder,
    /// and `arm-top` attached in a tmux pane), in `--pairs` alternating runs of
    /// `--pair-cycles`: what watching the loop costs it, like for like.
    fn onlookers(&mut self) -> Result<()> {
        let (s, _) = self
            .default
            .config()
            .unwrap_or((WaitStrategy::Futex, Placement::SameCore));
        for i in 0..self.args.pairs {
            for watched in [false, true] {
                self.closed_loop(LoopRun {
                    wait: s,
                    placement: Placement::SameCore,
                    rate: DEFAULT_RATE_HZ,
                    n: 2,
                    cycles: self.args.pair_cycles,
                    lockstep: false,
                    watched: Some((i, watched)),
                    launcher_defaults: false,
                })?;
            }
        }
        Ok(())
    }

    /// Step 3: strategy × placement at the first rate, each followed by its ring.
    fn plan_sweep(&mut self) -> Result<()> {
        let fac = self.args.default_factor.max(1);
        let rate0 = self.rate0();
        for p in self.args.placements.clone() {
            for s in self.args.strategies.clone() {
                let c = if self.default.is(s, p) {
                    fac * self.args.cycles
                } else {
                    self.args.cycles
                };
                self.loop_at(s, p, rate0, c)?;
                self.ring(s, p, rate0, c)?;
            }
        }
        Ok(())
    }

    /// Steps 4 and 5: the default at the other rates (the highest gets --long-cycles),
    /// then the low-latency option (lowest median of step 3), each followed by its ring.
    fn plan_rates(&mut self) -> Result<()> {
        let n_cycles = self.args.cycles;
        let fac = self.args.default_factor.max(1);
        let max_rate = self.max_rate();
        let others: Vec<f64> = self.args.rates.iter().copied().skip(1).collect();
        let default = self.default.config();
        if let Some((s, p)) = default {
            for &r in &others {
                let c = if r == max_rate {
                    self.long_cycles
                } else {
                    fac * n_cycles
                };
                self.loop_at(s, p, r, c)?;
                self.ring(s, p, r, n_cycles)?;
            }
        }
        if let Some((s, p)) = self.fastest(self.rate0()).filter(|f| Some(*f) != default) {
            for &r in &others {
                self.loop_at(s, p, r, n_cycles)?;
                self.ring(s, p, r, n_cycles)?;
            }
        }
        Ok(())
    }

    /// The placements of the two-process runs (ping-pong, lockstep): one core and two.
    fn pair_placements(&self) -> Vec<Placement> {
        self.args
            .placements
            .iter()
            .copied()
            .filter(|p| matches!(p, Placement::SameCore | Placement::Spread))
            .collect()
    }

    /// Step 8: lockstep through the three processes for each strategy but busy.
    fn plan_lockstep(&mut self, cycles: u64) -> Result<()> {
        for p in self.pair_placements() {
            for s in self.args.strategies.clone() {
                if s == WaitStrategy::Busy {
                    eprintln!("arm-bench: lockstep busy + {} skipped: three spinning processes on two cores put two spinners on one core, which wait a scheduler slice per hand-off (~100 cycles/s)", p.name());
                    continue;
                }
                self.closed_loop(LoopRun {
                    wait: s,
                    placement: p,
                    rate: self.rate0(),
                    n: 2,
                    cycles,
                    lockstep: true,
                    watched: None,
                    launcher_defaults: false,
                })?;
            }
        }
        Ok(())
    }

    /// The low-latency option at `rate` (see [`report::low_latency_pick`]).
    fn fastest(&self, rate: f64) -> Option<(WaitStrategy, Placement)> {
        let sweep: Vec<&Run> = self
            .report
            .runs
            .iter()
            .filter(|r| r.name == names::LOOP && r.same_rate(Some(rate)) && r.n_links == Some(2))
            .filter(|r| !r.timed_out && r.p50_ns.is_some_and(|v| v > 0))
            .collect();
        let best = report::low_latency_pick(&sweep)?;
        Some((
            strategy_from_name(&best.strategy)?,
            Placement::from_name(&best.placement)?,
        ))
    }
}
