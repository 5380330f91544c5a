//! A minimal stage: a filter that republishes every state estimate unchanged, between the
//! estimator and the controller. It shows what a stage is (`arm_stage::Stage`: its input and
//! output contract, its CSV row, one allocation-free `step`) and how a topology adds one:
//! `config/topology-filter.toml` runs the loop through it with
//! `arm-launch --topology config/topology-filter.toml`, and the launcher gives it its
//! services and file names (`arm_stage::StageArgs`). Replace `step` with your filter.

use std::collections::BTreeMap;

use arm_ipc::{CommonArgs, OnDriverLoss};
use arm_schema::Role;
use arm_stage::records::StageRow;
use arm_stage::{stage_main, NoParams, Stage, StageArgs, StageOptions};
use clap::Parser;
use shared_types::StateEstimate;

#[derive(Debug, Parser)]
#[command(name = "pass-through-stage")]
struct Args {
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    names: StageArgs,
    /// Check the driver's liveness when no estimate arrived for this long [s].
    #[arg(long, default_value_t = 0.5)]
    peer_timeout_s: f64,
}

/// Its CSV log: which estimate it forwarded, and how long that took.
#[derive(Debug, Clone, Copy)]
struct FilterRow {
    seq: u64,
    compute_ns: u64,
}

impl StageRow for FilterRow {
    fn header(_n: usize) -> String {
        "seq,compute_ns".to_owned()
    }

    fn format(r: &Self, out: &mut String) {
        use std::fmt::Write as _;
        let _ = write!(out, "{},{}", r.seq, r.compute_ns);
    }

    fn set_compute_ns(&mut self, ns: u64) {
        self.compute_ns = ns;
    }
}

struct PassThrough {
    n: usize,
    invalid: u64,
}

impl Stage for PassThrough {
    type Input = StateEstimate;
    type Output = StateEstimate;
    type Row = FilterRow;
    // A stage beyond the paper's loop: the topology names it.
    const ROLE: Role = Role::Stage;
    const UPSTREAM: Role = Role::Estimator;
    const INPUT_NAME: &'static str = "estimates";

    fn n(&self) -> usize {
        self.n
    }

    fn step(&mut self, input: &StateEstimate, output: &mut StateEstimate) -> FilterRow {
        // The whole estimate, header and flags included (a flagged estimate stays flagged);
        // the loop stamps the times.
        *output = *input;
        if input.header.has(StateEstimate::FLAG_INVALID_INPUT) {
            self.invalid += 1;
        }
        FilterRow {
            seq: input.header.seq,
            compute_ns: 0,
        }
    }

    fn reset(&mut self) {}

    fn invalid_inputs(&self) -> u64 {
        self.invalid
    }

    fn counters(&self) -> BTreeMap<String, u64> {
        BTreeMap::new()
    }

    type Params = NoParams;

    fn params(&self) -> NoParams {
        NoParams
    }

    fn retune(&mut self, _tuning: &mut ()) -> Result<(), &'static str> {
        Ok(())
    }

    fn upstream_epoch(input: &StateEstimate) -> Option<u32> {
        Some(input.header.param_epoch)
    }
}

fn main() -> std::process::ExitCode {
    let a = Args::parse();
    let options =
        StageOptions::new(a.peer_timeout_s, OnDriverLoss::Stop).with_names(a.names.clone());
    stage_main(&a.common, options, || -> anyhow::Result<PassThrough> {
        // Links n from the scenario's `[arm]` (the inputs must say the same).
        let config = arm_driver::DriverConfig::load(a.common.config.as_deref())?;
        Ok(PassThrough {
            n: config.n(),
            invalid: 0,
        })
    })
}
