//! Synthetic session records for the clauses' unit tests: a well-behaved run, a run that
//! falls silent and goes safe, and the summary a driver would write for them.

use arm_schema::{DriverSummary, Fault, SafeStop};
use shared_types::{SensorSample, CONTRACT_VERSION, MAX_LINKS, NO_COMMAND_SEQ};

use crate::plan::CmdKind;
use crate::record::{ExitInfo, Seen, Sent, SessionRecord, Stall};

/// The period of the synthetic runs [ns] (1 kHz).
pub const T: u64 = 1_000_000;

/// Torque `u` on both joints of a 2-link arm.
fn both(u: f64) -> [f64; MAX_LINKS] {
    let mut torque = [0.0; MAX_LINKS];
    torque[..2].fill(u);
    torque
}

/// A sample of a 2-link run with torque `u` on both joints.
pub fn sample(seq: u64, t_pub: u64, applied: u64, u: f64, flags: u32) -> Seen {
    Seen {
        seq,
        flags,
        contract_version: CONTRACT_VERSION,
        n_links: 2,
        sim_time_s: seq as f64 * 1e-3,
        t_publish_ns: t_pub,
        t_receive_ns: t_pub + 50_000,
        applied_cmd_seq: applied,
        applied_torque_nm: both(u),
    }
}

/// A command answering `seq` with torque `u` on both joints, sent at `t`.
pub fn sent(seq: u64, t: u64, kind: CmdKind, u: f64) -> Sent {
    Sent {
        seq,
        kind,
        flags: 0,
        torque_nm: both(u),
        t_sent_ns: t,
    }
}

/// A delay of the checker's own of `ns`, measured at `end_ns`.
pub fn stall(end_ns: u64, ns: u64) -> Stall {
    Stall { end_ns, ns }
}

/// A well-behaved run of `len` ticks at period T, every sample answered with torque
/// `seq`, applied on the next tick; the driver exited 0.
pub fn good_run(len: u64) -> SessionRecord {
    let mut r = SessionRecord::for_test("nominal");
    for k in 0..len {
        let t = 10 * T + k * T;
        let applied = if k == 0 { NO_COMMAND_SEQ } else { k - 1 };
        let u = if k == 0 { 0.0 } else { (k - 1) as f64 };
        r.samples.push(sample(k, t, applied, u, 0));
        r.sent.push(sent(k, t + 100_000, CmdKind::Good, k as f64));
    }
    r.exit = Some(ExitInfo {
        code: Some(0),
        signal: None,
        t_exit_ns: 0,
        killed_by_checker: false,
    });
    r.cycles = len;
    r
}

/// Commands up to `k0`, then silence; safe from sample `s1` on.
pub fn stale_run(k0: u64, s1: u64, len: u64) -> SessionRecord {
    let mut r = SessionRecord::for_test("stale");
    for k in 0..len {
        let t = 10 * T + k * T;
        let (applied, u, flags) = if k >= s1 {
            (NO_COMMAND_SEQ, 0.0, SensorSample::FLAG_SAFE_STATE)
        } else if k == 0 {
            (NO_COMMAND_SEQ, 0.0, 0)
        } else {
            let a = (k - 1).min(k0);
            (a, a as f64, 0)
        };
        r.samples.push(sample(k, t, applied, u, flags));
        if k <= k0 {
            r.sent.push(sent(k, t + 100_000, CmdKind::Good, k as f64));
        }
    }
    r
}

/// A stale-command stop as the summary reports it.
pub fn stale_stop(cycle: u64, last_good_cycle: u64, time_to_safe_ns: u64) -> SafeStop {
    SafeStop {
        fault: Fault::StaleCommand,
        cycle,
        last_good_cycle,
        time_to_safe_ns,
        host_stall_ns: 0,
        stale_ticks: 0,
        at_mono_ns: 0,
        detail: "no fresh command".to_owned(),
    }
}

/// The summary of a driver that ran `cycles` ticks and stopped safe with `safe_stop`.
pub fn summary(cycles: u64, safe_stop: Option<SafeStop>) -> DriverSummary {
    DriverSummary {
        cycles,
        safe_events: safe_stop.iter().cloned().collect(),
        safe_stop,
        has_truth: true,
        ..DriverSummary::empty("sim", CONTRACT_VERSION)
    }
}
