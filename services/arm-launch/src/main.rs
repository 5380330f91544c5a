//! `arm-launch`: starts estimator, controller and driver (or a driver) as three processes for
//! each NDO setting, supervises them, and turns their logs into `run.csv`, `timing.csv`,
//! `summary.json`, the paper's plots and the results table. `scripts/run.sh` calls it.
//!
//! Supervision: if one process fails, the others are stopped and its error is shown (a
//! failed estimator or controller after the driver's watchdog put the arm in its safe
//! state, a safe stop of the run); Ctrl-C (SIGINT) or SIGTERM is forwarded, every process
//! flushes its log, and the results of what ran are still written.
//!
//! Before the first real-time run a preflight measures the host's wake-up jitter on the
//! cores the processes use (`arm_ipc::preflight`) and says whether a host pause could
//! trip the command watchdog. A run that ended in the safe state, or did not complete, gets
//! no control result (`completed: false`, null errors) and a non-zero exit code.
//!
//! One launch per domain ([`lock`]); the processes it starts die with it
//! (`arm_ipc::parent`).
//!
//! Several arms at once (`--arms K`, `--arm FILE ...`): [`fleet`] starts one launch like
//! this per arm, on a tick grid they share.
//!
//! Modules: [`args`] (command line), [`placement`] (cores and priorities), [`preflight`],
//! [`script`] (`--param-script`), [`supervise`] (the processes of one run), [`merge`] (their logs and summaries into the
//! run's results), [`outcome`] (how a run ended, the exit code), [`run`] (the sequence).

mod args;
mod fleet;
mod lock;
mod merge;
mod outcome;
mod placement;
mod preflight;
mod run;
mod script;
mod supervise;

use clap::Parser;

fn main() {
    let args = args::Args::parse();
    if args.arm_name.is_some() {
        // One arm of a launch of several: it goes when that launch goes.
        arm_ipc::parent::die_with_launcher();
    }
    let result = if args.several_arms() {
        fleet::run(&args)
    } else {
        run::run(args)
    };
    match result {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("arm-launch: error: {e:#}");
            // A domain another launch holds is refused like a bad command line.
            let refused = matches!(
                e.downcast_ref::<lock::LockError>(),
                Some(lock::LockError::Busy { .. } | lock::LockError::Foreign { .. })
            );
            std::process::exit(if refused { 2 } else { 1 });
        }
    }
}
