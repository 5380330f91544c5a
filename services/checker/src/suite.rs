//! The clause list, the sessions that provoke them, and the evaluation of a whole run.

use arm_control::config::{OverLimit, Scenario};
use nix::sys::signal::Signal;

use crate::clauses::{self, ClauseResult};
use crate::plan::{CmdKind, Injection, Plan};
use crate::session::{SessionRecord, SessionSpec};

/// A contract clause and the session it is judged on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Clause {
    /// Name, as in the report and `--only`.
    pub name: &'static str,
    /// Session it needs (`sequence_gaps`, `timestamps_monotonic` and `sample_headers` are
    /// judged on every session that ran, and need at least `nominal`).
    pub session: &'static str,
    /// One line for `--list`.
    pub what: &'static str,
}

/// Every clause, in report order.
pub const CLAUSES: &[Clause] = &[
    Clause {
        name: "rate_and_jitter",
        session: "nominal",
        what: "mean tick period within 1 % of 1/rate, p99 |jitter| < 0.5 period (from tick 1)",
    },
    Clause {
        name: "sequence_gaps",
        session: "nominal",
        what: "header.seq = 0, 1, 2, ... without gaps or repeats (every session)",
    },
    Clause {
        name: "timestamps_monotonic",
        session: "nominal",
        what: "t_publish_ns strictly increasing on CLOCK_MONOTONIC, sim_time_s non-decreasing",
    },
    Clause {
        name: "sample_headers",
        session: "nominal",
        what: "header.contract_version = CONTRACT_VERSION, header.n_links = scenario n",
    },
    Clause {
        name: "commands_applied",
        session: "nominal",
        what: "sample k+1 reports applied_cmd_seq = k and command k's torque",
    },
    Clause {
        name: "safe_state_on_stale_command",
        session: "stale",
        what: "FLAG_SAFE_STATE by tick last + command_timeout_periods + 1; safe torque after",
    },
    Clause {
        name: "safe_stop_in_summary",
        session: "stale",
        what: "plant_summary.json safe_stop: fault, cycle, last_good_cycle, time_to_safe_ns",
    },
    Clause {
        name: "rate_without_commands",
        session: "stale",
        what: "the tick rate holds without commands (stale, then safe state), same limits",
    },
    Clause {
        name: "rejects_nan",
        session: "nan",
        what: "a command with NaN torque is never applied",
    },
    Clause {
        name: "rejects_inf",
        session: "inf",
        what: "a command with ±inf torque is never applied",
    },
    Clause {
        name: "rejects_over_limit",
        session: "over_limit",
        what: "over_limit = \"reject\": a command beyond torque_limit_nm is never applied",
    },
    Clause {
        name: "clamps_over_limit",
        session: "clamp",
        what: "over_limit = \"clamp\": a command beyond the limit is applied clamped to ±limit",
    },
    Clause {
        name: "rearm",
        session: "rearm",
        what: "in the safe state only a command with FLAG_REARM resumes control",
    },
    Clause {
        name: "shutdown_sigint",
        session: "sigint",
        what: "SIGINT: FLAG_STOPPING sample, exit 0 within 2 s, complete plant.csv and summary",
    },
    Clause {
        name: "shutdown_sigterm",
        session: "sigterm",
        what: "SIGTERM: the same",
    },
    Clause {
        name: "refuses_wrong_contract_version",
        session: "version",
        what: "a command of another contract version: exit non-zero naming the contract",
    },
];

/// Looks up a clause by name.
pub fn clause(name: &str) -> Option<&'static Clause> {
    CLAUSES.iter().find(|c| c.name == name)
}

/// Knobs of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SuiteOptions {
    /// Rate the driver must tick at [Hz].
    pub expect_rate_hz: f64,
    /// Length of the nominal session the rate is measured over [s].
    pub rate_window_s: f64,
}

/// The sessions needed for `selected` clauses, in run order. `base` is the user's scenario;
/// sessions about limits override its `safety.over_limit`.
pub fn sessions(base: &Scenario, selected: &[&Clause], opts: &SuiteOptions) -> Vec<SessionSpec> {
    let rate = base.timing.rate_hz;
    let ticks = |s: f64| (s * rate).round().max(1.0) as u64;
    // Warm-up before anything is provoked: 0.1 s, at least 50 ticks.
    let warm = ticks(0.1).max(50);
    let p = u64::from(base.safety.command_timeout_periods);
    let wanted = |name: &str| selected.iter().any(|c| c.session == name);
    // Sessions that do not test the watchdog get a wider one (50 ms, at least 20 periods),
    // so that a host stall starving the checker for a few periods does not put the driver
    // in its safe state and spoil what the session does test. `stale` and `rearm` keep the
    // scenario's own timeout.
    let widened = {
        let mut s = base.clone();
        let wide = ticks(0.05).max(20).min(u64::from(u32::MAX)) as u32;
        s.safety.command_timeout_periods = s.safety.command_timeout_periods.max(wide);
        s
    };
    let with_limit = |mode: OverLimit| {
        let mut s = widened.clone();
        s.safety.over_limit = mode;
        s
    };
    let inject = |kind: CmdKind, values: [f64; 3]| {
        let links = [Some(0), Some(base.n() - 1), None];
        Plan::Inject {
            at: (0..3)
                .map(|i| {
                    (
                        warm + 20 * i as u64,
                        Injection {
                            kind,
                            link: links[i],
                            value: values[i],
                        },
                    )
                })
                .collect(),
        }
    };
    let injected_cycles = warm + 80;
    let mut v = Vec::new();
    let mut add = |name: &'static str, scenario: Scenario, cycles: u64, plan: Plan| {
        if wanted(name) {
            v.push(SessionSpec {
                name,
                scenario,
                cycles,
                plan,
            });
        }
    };
    add(
        "nominal",
        widened.clone(),
        1 + ticks(opts.rate_window_s),
        Plan::AnswerAll,
    );
    // The silent tail is long enough (0.5 s, at least 100 ticks) that one late tick at either
    // end moves `rate_without_commands`' mean period by well under its 1 % limit.
    add(
        "stale",
        base.clone(),
        warm + p + 1 + ticks(0.5).max(100),
        Plan::SilentAfter { last: warm },
    );
    add(
        "rearm",
        base.clone(),
        warm + p + 1 + 5 + 2 * warm,
        Plan::Rearm {
            last: warm,
            ignored: 5,
            first_safe: None,
            rearmed: false,
        },
    );
    add(
        "nan",
        widened.clone(),
        injected_cycles,
        inject(CmdKind::Nan, [f64::NAN; 3]),
    );
    add(
        "inf",
        widened.clone(),
        injected_cycles,
        inject(
            CmdKind::Inf,
            [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY],
        ),
    );
    add(
        "over_limit",
        with_limit(OverLimit::Reject),
        injected_cycles,
        inject(CmdKind::OverLimit, [1.5, -1.5, 1.01]),
    );
    add(
        "clamp",
        with_limit(OverLimit::Clamp),
        injected_cycles,
        inject(CmdKind::OverLimit, [1.5, -1.5, 1.01]),
    );
    for (name, signal) in [("sigint", Signal::SIGINT), ("sigterm", Signal::SIGTERM)] {
        add(
            name,
            widened.clone(),
            ticks(60.0),
            Plan::SignalAt {
                at: 3 * warm,
                signal,
                sent: false,
            },
        );
    }
    add(
        "version",
        widened.clone(),
        warm + ticks(2.0),
        Plan::BadContractAt { at: warm },
    );
    v
}

/// Attempts per session: a spoiled session (see [`spoiled`]) is run again, up to this often.
pub const ATTEMPTS: u32 = 4;

/// Why a session's run cannot test what it is for, if it cannot: for the watchdog sessions
/// (the scenario's timeout, often 2 periods), a safe state already during the warm-up that a
/// host stall explains (the checker answered late, or the host started a tick late; see
/// [`clauses::stall_excuse`]). Such a run is repeated. A safe state with every command on
/// time is the driver's fault: not spoiled, the clause fails.
pub fn spoiled(spec: &SessionSpec, rec: &SessionRecord) -> Option<String> {
    let last = spec.plan.warm_up_end()?;
    let s = rec.ticks().find(|s| s.seq <= last && s.safe())?;
    let why = clauses::stall_excuse(rec, s.seq)?;
    Some(format!(
        "safe state at sample {} during the warm-up (0..={last}): {why}",
        s.seq
    ))
}

/// Why a failed rate clause of this session may be the host's doing, if it may: the
/// hypervisor took at least as much CPU time from the VM during the session (/proc/stat
/// steal, give or take its 10 ms resolution) as the periods overshoot the jitter limit in
/// all. A vCPU taken away for 20 ms is one 20 ms period, however good the driver. Such a
/// session is run again (up to [`ATTEMPTS`]); its last run is judged. On bare metal steal is
/// 0 and nothing is excused; a driver ticking at the wrong rate overshoots by far more.
pub fn rate_spoiled(rec: &SessionRecord, expect_rate_hz: f64) -> Option<String> {
    let r = match rec.name {
        "nominal" => clauses::rate_and_jitter(rec, expect_rate_hz),
        "stale" => clauses::rate_without_commands(rec, expect_rate_hz),
        _ => return None,
    };
    if r.pass || rec.error.is_some() {
        return None;
    }
    let steal = rec.host_steal_ms.filter(|&ms| ms > 0.0)?;
    let over_ms = r.values.get("jitter_over_limit_ns")? / 1e6;
    (over_ms <= steal + arm_service::host::MS_PER_TICK).then(|| {
        format!(
            "{} failed ({}) while the host took {steal:.0} ms of CPU time from the VM, \
             against {over_ms:.1} ms of periods beyond the jitter limit",
            r.name, r.measured
        )
    })
}

/// Judges `selected` clauses on the sessions that ran.
pub fn evaluate(
    selected: &[&Clause],
    records: &[SessionRecord],
    opts: &SuiteOptions,
) -> Vec<ClauseResult> {
    let find = |name: &str| records.iter().find(|r| r.name == name);
    let all: Vec<&SessionRecord> = records.iter().collect();
    selected
        .iter()
        .filter_map(|c| {
            let rec = find(c.session)?;
            let mut result = match c.name {
                "rate_and_jitter" => clauses::rate_and_jitter(rec, opts.expect_rate_hz),
                "sequence_gaps" => clauses::sequence_gaps(&all),
                "timestamps_monotonic" => clauses::timestamps_monotonic(&all),
                "sample_headers" => clauses::sample_headers(&all),
                "commands_applied" => clauses::commands_applied(rec),
                "safe_state_on_stale_command" => clauses::safe_state_on_stale_command(rec),
                "safe_stop_in_summary" => clauses::safe_stop_in_summary(rec),
                "rate_without_commands" => clauses::rate_without_commands(rec, opts.expect_rate_hz),
                "rejects_nan" => clauses::rejects(c.name, rec, CmdKind::Nan),
                "rejects_inf" => clauses::rejects(c.name, rec, CmdKind::Inf),
                "rejects_over_limit" => clauses::rejects(c.name, rec, CmdKind::OverLimit),
                "clamps_over_limit" => clauses::clamps_over_limit(rec),
                "rearm" => clauses::rearm(rec),
                "shutdown_sigint" => clauses::shutdown(c.name, rec, Signal::SIGINT),
                "shutdown_sigterm" => clauses::shutdown(c.name, rec, Signal::SIGTERM),
                "refuses_wrong_contract_version" => clauses::refuses_wrong_contract_version(rec),
                other => unreachable!("clause {other} has no evaluator"),
            };
            if !rec.retried.is_empty() {
                result.note(format!(
                    "session {} run {} times, spoiled before: {}",
                    rec.name,
                    rec.retried.len() + 1,
                    rec.retried.join("; ")
                ));
            }
            Some(result)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_clause_has_a_session_that_is_built() {
        let base = Scenario::paper_two_link();
        let all: Vec<&Clause> = CLAUSES.iter().collect();
        let opts = SuiteOptions {
            expect_rate_hz: 1000.0,
            rate_window_s: 2.0,
        };
        let specs = sessions(&base, &all, &opts);
        for c in CLAUSES {
            assert!(
                specs.iter().any(|s| s.name == c.session),
                "{} needs session {}",
                c.name,
                c.session
            );
        }
        let nominal = specs.iter().find(|s| s.name == "nominal").unwrap();
        assert_eq!(nominal.cycles, 2001);
        let clamp = specs.iter().find(|s| s.name == "clamp").unwrap();
        assert_eq!(clamp.scenario.safety.over_limit, OverLimit::Clamp);
        // Only the watchdog sessions keep the scenario's timeout.
        for s in &specs {
            let p = s.scenario.safety.command_timeout_periods;
            match s.name {
                "stale" | "rearm" => assert_eq!(p, base.safety.command_timeout_periods),
                _ => assert_eq!(p, 50, "{}", s.name),
            }
        }
    }

    #[test]
    fn only_the_sessions_of_selected_clauses_run() {
        let base = Scenario::paper_two_link();
        let opts = SuiteOptions {
            expect_rate_hz: 1000.0,
            rate_window_s: 2.0,
        };
        let sel = [clause("rejects_nan").unwrap()];
        let specs = sessions(&base, &sel, &opts);
        assert_eq!(specs.len(), 1);
        assert_eq!(specs[0].name, "nan");
    }

    #[test]
    fn warm_up_safe_state_spoils_a_watchdog_session_only_when_a_stall_explains_it() {
        use crate::session::{Seen, Sent};
        let base = Scenario::paper_two_link();
        let spec = SessionSpec {
            name: "stale",
            scenario: base,
            cycles: 200,
            plan: Plan::SilentAfter { last: 100 },
        };
        let t = 1_000_000u64;
        let mut rec = SessionRecord {
            cycles: 200,
            ..SessionRecord::for_test("stale")
        };
        for k in 0..120u64 {
            let flags = if k >= 30 {
                arm_types::SensorSample::FLAG_SAFE_STATE
            } else {
                0
            };
            rec.samples.push(Seen {
                seq: k,
                flags,
                contract_version: arm_types::CONTRACT_VERSION,
                n_links: 2,
                sim_time_s: 0.0,
                t_publish_ns: k * t,
                t_receive_ns: k * t + 10_000,
                applied_cmd_seq: arm_types::NO_COMMAND_SEQ,
                applied_torque_nm: [0.0; arm_types::MAX_LINKS],
            });
            rec.sent.push(Sent {
                seq: k,
                kind: CmdKind::Good,
                flags: 0,
                torque_nm: [0.0; arm_types::MAX_LINKS],
                t_sent_ns: k * t + 20_000,
            });
        }
        // Every command on time, yet safe at 30: the driver's doing, not spoiled.
        assert_eq!(spoiled(&spec, &rec), None);
        // Command 28 sent after sample 29: a stall explains it, run again.
        rec.sent[28].t_sent_ns = 29 * t + 1;
        assert!(spoiled(&spec, &rec).is_some());
        // Sessions without a warm-up are never spoiled.
        let nominal = SessionSpec {
            plan: Plan::AnswerAll,
            ..spec
        };
        assert_eq!(spoiled(&nominal, &rec), None);
    }

    /// A nominal session of 500 ticks at 1 kHz published at `t_pub(k)`.
    fn nominal_record(t_pub: impl Fn(u64) -> u64, steal_ms: Option<f64>) -> SessionRecord {
        use crate::session::Seen;
        let samples = (0..500u64)
            .map(|k| Seen {
                seq: k,
                flags: 0,
                contract_version: arm_types::CONTRACT_VERSION,
                n_links: 2,
                sim_time_s: 0.0,
                t_publish_ns: t_pub(k),
                t_receive_ns: t_pub(k) + 10_000,
                applied_cmd_seq: arm_types::NO_COMMAND_SEQ,
                applied_torque_nm: [0.0; arm_types::MAX_LINKS],
            })
            .collect();
        SessionRecord {
            cycles: 500,
            samples,
            host_steal_ms: steal_ms,
            ..SessionRecord::for_test("nominal")
        }
    }

    #[test]
    fn a_failed_rate_is_run_again_only_when_the_hosts_steal_covers_the_overshoot() {
        let p = 1_000_000u64;
        // One tick 20 ms late (a vCPU taken away): the mean period is 4 % long.
        let gap = |k: u64| k * p + if k >= 250 { 20 * p } else { 0 };
        let rec = nominal_record(gap, Some(30.0));
        assert!(!clauses::rate_and_jitter(&rec, 1000.0).pass);
        let why = rate_spoiled(&rec, 1000.0).expect("30 ms of steal covers a 19.5 ms overshoot");
        assert!(why.contains("30 ms"), "{why}");
        // The same run without steal (bare metal) or with too little: the driver's fault.
        assert_eq!(rate_spoiled(&nominal_record(gap, Some(0.0)), 1000.0), None);
        assert_eq!(rate_spoiled(&nominal_record(gap, None), 1000.0), None);
        assert_eq!(rate_spoiled(&nominal_record(gap, Some(5.0)), 1000.0), None);
        // A driver ticking at 500 Hz overshoots by 0.5 ms every period: never the host's.
        let slow = nominal_record(|k| 2 * k * p, Some(100.0));
        assert!(!clauses::rate_and_jitter(&slow, 1000.0).pass);
        assert_eq!(rate_spoiled(&slow, 1000.0), None);
        // A passing rate is not spoiled, and other sessions are not judged on rate.
        let good = nominal_record(|k| k * p, Some(100.0));
        assert_eq!(rate_spoiled(&good, 1000.0), None);
        let nan = SessionRecord {
            name: "nan",
            ..nominal_record(gap, Some(30.0))
        };
        assert_eq!(rate_spoiled(&nan, 1000.0), None);
    }

    #[test]
    fn a_safety_variant_of_the_paper_scenario_round_trips_through_toml() {
        let mut s = Scenario::paper_two_link();
        s.safety.over_limit = OverLimit::Clamp;
        let dir = std::env::temp_dir().join(format!("arm-checker-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.toml");
        crate::session::write_scenario(&path, &s).unwrap();
        let back = Scenario::from_file(&path).unwrap();
        assert_eq!(back.safety.over_limit, OverLimit::Clamp);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
