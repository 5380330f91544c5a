//! `arm-param`: reads and changes the live parameters of a running loop over iceoryx2
//! request-response (`arm/params`).
//!
//! ```text
//! arm-param get
//! arm-param set ndo.c 30
//! arm-param set ndo.compensation off
//! arm-param set lqr.setpoint_rad 0.2,0
//! arm-param set ndo.c 30 --at-cycle 5000
//! ```
//!
//! A change is validated by the estimator and the controller against the same rules as the
//! config file and is refused with the reason otherwise (exit code 2). Accepted, it takes
//! effect on both at the same cycle, which `set` prints once it happened. A change for a later
//! cycle waits (at most 16 per stage); waiting changes take effect in cycle order, whatever
//! order they were set in, and `get` lists them as `# pending:` under the values in force.
//! Exit code 1: the loop did not answer (not running on this `--domain`?).
//!
//! From another machine, through the loop's `arm-bridge` (started with an access file that
//! lists this user under `command`):
//!
//! ```text
//! arm-param --connect tcp/cell1:7447 --user operator --password-file ~/.arm-pw set ndo.c 30
//! ```
//!
//! The change takes the same path as a local one: the bridge forwards it to `arm/params`,
//! where the stages validate, schedule and stamp it.

use std::process::ExitCode;
use std::time::Duration;

use arm_ipc::parse_domain;
use arm_remote::client::{Params, Remote};
use arm_stage::params::ParamClientError;
use clap::{Parser, Subcommand};

/// Reads and changes the live parameters of a running arm control loop.
#[derive(Debug, Parser)]
#[command(name = "arm-param", version)]
struct Args {
    /// iceoryx2 domain of the run.
    #[arg(long, value_name = "NAME", default_value = "arm", value_parser = parse_domain)]
    domain: String,
    /// How long to wait for the stages' answers [s].
    #[arg(long, default_value_t = 3.0)]
    timeout_s: f64,
    #[command(flatten)]
    remote: Remote,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Prints the live parameters and where each stage's loop is.
    Get,
    /// Sets a live parameter: `ndo.c`, `ndo.compensation` (on/off) or `lqr.setpoint_rad`
    /// (n comma-separated link angles).
    Set {
        /// The parameter.
        name: String,
        /// Its new value.
        value: String,
        /// The first cycle it may take effect at (default: the next; a cycle already passed:
        /// the next). Changes waiting for their cycle take effect in cycle order.
        #[arg(long, value_parser = clap::value_parser!(u64).range(..u64::MAX))]
        at_cycle: Option<u64>,
    },
}

fn main() -> ExitCode {
    let a = Args::parse();
    if !(a.timeout_s.is_finite() && a.timeout_s > 0.0 && a.timeout_s <= 600.0) {
        eprintln!("arm-param: --timeout-s must be in (0, 600]");
        return ExitCode::from(2);
    }
    let run = || -> Result<(), ParamClientError> {
        let name = format!("arm-param-{}", std::process::id());
        let client = Params::open(
            &a.remote,
            &a.domain,
            &name,
            Duration::from_secs_f64(a.timeout_s),
        )?;
        match &a.command {
            Command::Get => {
                let answers = client.get()?;
                let first = answers
                    .first()
                    .ok_or_else(|| ParamClientError::NoAnswer("no stage answered".into()))?;
                print!("{}", first.text);
                for s in &answers {
                    let at = s
                        .cycle
                        .map_or_else(|| "no cycle yet".to_owned(), |c| format!("at cycle {c}"));
                    println!(
                        "# {}: {at}, parameter epoch {} (since cycle {})",
                        s.role, s.applied_epoch, s.applied_cycle
                    );
                }
            }
            Command::Set {
                name,
                value,
                at_cycle,
            } => {
                if name == "motion.goal" {
                    // A goal is planned for one exact cycle and both stages must agree on
                    // the plan: that is arm-move's protocol, not a plain change's.
                    return Err(ParamClientError::Refused(
                        "goals are given with arm-move (to, path, cancel), which starts them \
                         at a cycle both stages can plan for"
                            .into(),
                    ));
                }
                let out = client.set(name, value, *at_cycle)?;
                match out.cycle {
                    Some(c) => println!(
                        "{}: in effect from cycle {c} (epoch {})",
                        out.description, out.epoch
                    ),
                    None => println!(
                        "{}: scheduled (epoch {}){}",
                        out.description,
                        out.epoch,
                        at_cycle.map_or(String::new(), |c| format!(" for cycle {c}"))
                    ),
                }
            }
        }
        Ok(())
    };
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e @ ParamClientError::Refused(_)) => {
            eprintln!("arm-param: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("arm-param: {e}");
            ExitCode::FAILURE
        }
    }
}
