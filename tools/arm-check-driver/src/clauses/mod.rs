//! The contract clauses, each judged from the [`SessionRecord`]s alone (pure functions, unit
//! tested on synthetic records), one file per group: the sample stream (`stream`), the
//! tick rate (`rate`), what is done with each command (`commands`), the watchdog (`stale`),
//! the re-arm (`rearm`) and how the driver ends (`exit`). `result` builds a
//! [`ClauseResult`]; `evidence` reads the records (which command answered which sample, and
//! whose fault a command not applied was).
//!
//! Two clauses are *timing* clauses (`rate_and_jitter`, `rate_without_commands`): their
//! figures measure how the host scheduled the driver as much as the driver, and a person
//! judges them against the host's jitter. Every other clause is judged by order and count,
//! with bounds a stalled host still meets:
//!
//! - Commands the checker itself sent too late to be applied (less than a tenth of a period
//!   before the next sample was published) prove nothing about the driver and are left out
//!   of the judgement when the checker's own measured delay accounts for the lateness: the
//!   time its answering thread waited to run (the kernel's run-queue delay of the thread)
//!   and took from receiving the sample to sending the answer, never the driver's stamps
//!   alone. So are misses on ticks the host visibly started late (the next sample
//!   published over a tenth of a period behind the driver's schedule, or over 1.25 periods
//!   after the previous one): a driver descheduled past its deadline misses a command that
//!   arrived in time. All are counted; the clause needs at least as many commands judged as
//!   the checker sent late, and at most 1 % of them (plus the periods the host took from
//!   the VM) excused as host-late or late by the stamps alone, so a driver whose stamps make
//!   many commands look late fails.
//! - Samples the checker's own subscriber queue overwrote while the host did not run it are
//!   no sequence gap of the driver's.
//! - A safe state before the checker fell silent is judged as the stale-command stop it is
//!   when a command of its timeout window came late or not at all, or a tick of it started
//!   late (a host stall of the checker or the driver); with every command on time it fails.
//!
//! [`SessionRecord`]: crate::record::SessionRecord

mod commands;
mod evidence;
mod exit;
#[cfg(test)]
mod fixtures;
mod rate;
mod rearm;
mod result;
mod stale;
mod stream;

pub use commands::{clamps_over_limit, commands_applied, rejects};
pub use evidence::stall_excuse;
pub use exit::{refuses_wrong_contract_version, shutdown};
pub use rate::{rate_and_jitter, rate_without_commands};
pub use rearm::rearm;
pub use result::ClauseResult;
pub use stale::{safe_state_on_stale_command, safe_stop_in_summary};
pub use stream::{sample_headers, sequence_gaps, timestamps_monotonic};

#[cfg(test)]
mod tests {
    use super::fixtures::good_run;
    use super::*;

    #[test]
    fn steady_run_passes_rate_gaps_timestamps_and_applied() {
        let r = good_run(200);
        assert!(rate_and_jitter(&r, 1000.0).pass);
        assert!(sequence_gaps(&[&r]).pass);
        assert!(timestamps_monotonic(&[&r]).pass);
        assert!(sample_headers(&[&r]).pass);
        let c = commands_applied(&r);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.values["checked"], 199.0);
    }
}
