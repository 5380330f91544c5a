//! The clause list, the sessions that provoke them, and the evaluation of a whole run.

use arm_control::config::{OverLimit, Scenario};
use nix::sys::signal::Signal;

use crate::clauses::{self, ClauseResult};
use crate::plan::{CmdKind, Injection, Plan};
use crate::record::SessionRecord;
use crate::session::SessionSpec;

/// A contract clause and the session it is judged on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Clause {
    /// Name, as in the report and `--only`.
    pub name: &'static str,
    /// A timing clause (rate, jitter): its figures measure how the host scheduled the driver
    /// as much as the driver itself. On a VM whose host pauses a vCPU now and then, a person
    /// judges them against the host's measured jitter; `--timing report` leaves them out of
    /// the exit status. Every other clause is judged by order and count, with bounds a
    /// stalled host still meets.
    pub timing: bool,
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
        timing: true,
        session: "nominal",
        what: "mean tick period within 1 % of 1/rate, p99 |jitter| < 0.5 period (from tick 1)",
    },
    Clause {
        name: "sequence_gaps",
        timing: false,
        session: "nominal",
        what: "header.seq = 0, 1, 2, ... without gaps or repeats (every session)",
    },
    Clause {
        name: "timestamps_monotonic",
        timing: false,
        session: "nominal",
        what: "t_publish_ns strictly increasing on CLOCK_MONOTONIC, sim_time_s non-decreasing",
    },
    Clause {
        name: "sample_headers",
        timing: false,
        session: "nominal",
        what: "header.contract_version = CONTRACT_VERSION, header.n_links = scenario n",
    },
    Clause {
        name: "commands_applied",
        timing: false,
        session: "nominal",
        what: "sample k+1 reports applied_cmd_seq = k and command k's torque",
    },
    Clause {
        name: "safe_state_on_stale_command",
        timing: false,
        session: "stale",
        what: "FLAG_SAFE_STATE by tick last + command_timeout_periods + 1; safe torque after",
    },
    Clause {
        name: "safe_stop_in_summary",
        timing: false,
        session: "stale",
        what: "driver_summary.json safe_stop: fault, cycle, last_good_cycle, time_to_safe_ns",
    },
    Clause {
        name: "rate_without_commands",
        timing: true,
        session: "stale",
        what: "the tick rate holds without commands (stale, then safe state), same limits",
    },
    Clause {
        name: "rejects_nan",
        timing: false,
        session: "nan",
        what: "a command with NaN torque is never applied",
    },
    Clause {
        name: "rejects_inf",
        timing: false,
        session: "inf",
        what: "a command with ±inf torque is never applied",
    },
    Clause {
        name: "rejects_over_limit",
        timing: false,
        session: "over_limit",
        what: "over_limit = \"reject\": a command beyond torque_limit_nm is never applied",
    },
    Clause {
        name: "clamps_over_limit",
        timing: false,
        session: "clamp",
        what: "over_limit = \"clamp\": a command beyond the limit is applied clamped to ±limit",
    },
    Clause {
        name: "rearm",
        timing: false,
        session: "rearm",
        what: "in the safe state only a command with FLAG_REARM resumes control",
    },
    Clause {
        name: "shutdown_sigint",
        timing: false,
        session: "sigint",
        what: "SIGINT: FLAG_STOPPING sample, exit 0 within 2 s, complete driver.csv and summary",
    },
    Clause {
        name: "shutdown_sigterm",
        timing: false,
        session: "sigterm",
        what: "SIGTERM: the same",
    },
    Clause {
        name: "refuses_wrong_contract_version",
        timing: false,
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
    /// Rate the driver must tick at \[Hz\].
    pub expect_rate_hz: f64,
    /// Length of the nominal session the rate is measured over \[s\].
    pub rate_window_s: f64,
}

/// What the sessions are built from: tick counts at the scenario's rate, the warm-up, the
/// scenario variants and the injection plans.
struct Planner<'a> {
    base: &'a Scenario,
    /// Warm-up before anything is provoked: 0.1 s, at least 50 ticks.
    warm: u64,
    /// [`INJECTIONS`] injections 0.05 s apart (at least 20 ticks): a command the checker
    /// itself sent too late proves nothing and is left out, and a clause needs more judged
    /// than left out, so there are enough that a loaded host (a build next to the check)
    /// spoiling a few does not leave the clause without evidence.
    spacing: u64,
    /// The base scenario with a wide watchdog, for the sessions that do not test it.
    widened: Scenario,
}

impl<'a> Planner<'a> {
    fn new(base: &'a Scenario) -> Self {
        let ticks = |s: f64| ticks(base, s);
        // Sessions that do not test the watchdog get a wide one (1 s, at least 20 periods),
        // so that a host stall starving the checker or the driver does not put the driver in
        // its safe state and take away what the session does test. `stale` and `rearm` keep
        // the scenario's own timeout; a stop there during the warm-up is judged as such (see
        // `clauses::safe_state_on_stale_command`).
        let mut widened = base.clone();
        let wide = ticks(1.0).max(20).min(u64::from(u32::MAX)) as u32;
        widened.safety.command_timeout_periods = widened.safety.command_timeout_periods.max(wide);
        Self {
            base,
            warm: ticks(0.1).max(50),
            spacing: ticks(0.05).max(20),
            widened,
        }
    }

    /// The widened scenario with `safety.over_limit = mode`.
    fn with_limit(&self, mode: OverLimit) -> Scenario {
        let mut s = self.widened.clone();
        s.safety.over_limit = mode;
        s
    }

    /// [`INJECTIONS`] injections of `kind` after the warm-up, in turn into the first joint,
    /// the last and all, with `values` in the same turn.
    fn inject(&self, kind: CmdKind, values: [f64; 3]) -> Plan {
        let links = [Some(0), Some(self.base.n() - 1), None];
        Plan::Inject {
            at: (0..INJECTIONS)
                .map(|i| {
                    let injection = Injection {
                        kind,
                        link: links[i % 3],
                        value: values[i % 3],
                    };
                    (self.warm + self.spacing * i as u64, injection)
                })
                .collect(),
        }
    }

    /// Cycles of an injection session: past the last injection.
    fn injected_cycles(&self) -> u64 {
        self.warm + (INJECTIONS as u64 - 1) * self.spacing + 40
    }
}

/// Invalid commands per injection session.
const INJECTIONS: usize = 12;

/// `s` seconds in ticks of `scenario` (at least 1).
fn ticks(scenario: &Scenario, s: f64) -> u64 {
    (s * scenario.timing.rate_hz).round().max(1.0) as u64
}

/// The sessions needed for `selected` clauses, in run order. `base` is the user's scenario;
/// sessions about limits override its `safety.over_limit`.
pub fn sessions(base: &Scenario, selected: &[&Clause], opts: &SuiteOptions) -> Vec<SessionSpec> {
    let p = Planner::new(base);
    let (warm, wide) = (p.warm, &p.widened);
    let timeout = u64::from(base.safety.command_timeout_periods);
    let spec = |name, scenario, cycles, plan| SessionSpec {
        name,
        scenario,
        cycles,
        plan,
    };
    let signal = |name, signal| {
        let plan = Plan::SignalAt {
            at: 3 * warm,
            signal,
            sent: false,
        };
        spec(name, wide.clone(), ticks(base, 60.0), plan)
    };
    let over = [1.5, -1.5, 1.01];
    let all = [
        spec(
            "nominal",
            wide.clone(),
            1 + ticks(base, opts.rate_window_s),
            Plan::AnswerAll,
        ),
        // The silent tail is long enough (0.5 s, at least 100 ticks) that one late tick at
        // either end moves `rate_without_commands`' mean period by well under its 1 % limit.
        spec(
            "stale",
            base.clone(),
            warm + timeout + 1 + ticks(base, 0.5).max(100),
            Plan::SilentAfter { last: warm },
        ),
        spec(
            "rearm",
            base.clone(),
            warm + timeout + 1 + 5 + 2 * warm,
            Plan::Rearm {
                last: warm,
                ignored: 5,
                first_safe: None,
            },
        ),
        spec(
            "nan",
            wide.clone(),
            p.injected_cycles(),
            p.inject(CmdKind::Nan, [f64::NAN; 3]),
        ),
        spec(
            "inf",
            wide.clone(),
            p.injected_cycles(),
            p.inject(
                CmdKind::Inf,
                [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY],
            ),
        ),
        spec(
            "over_limit",
            p.with_limit(OverLimit::Reject),
            p.injected_cycles(),
            p.inject(CmdKind::OverLimit, over),
        ),
        spec(
            "clamp",
            p.with_limit(OverLimit::Clamp),
            p.injected_cycles(),
            p.inject(CmdKind::OverLimit, over),
        ),
        signal("sigint", Signal::SIGINT),
        signal("sigterm", Signal::SIGTERM),
        spec(
            "version",
            wide.clone(),
            warm + ticks(base, 2.0),
            Plan::BadContractAt { at: warm },
        ),
    ];
    all.into_iter()
        .filter(|s| selected.iter().any(|c| c.session == s.name))
        .collect()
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
            let result = match c.name {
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
            debug_assert_eq!(result.timing, c.timing, "{}", c.name);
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
        // Only the watchdog sessions keep the scenario's timeout; the others get 1 s.
        for s in &specs {
            let p = s.scenario.safety.command_timeout_periods;
            match s.name {
                "stale" | "rearm" => assert_eq!(p, base.safety.command_timeout_periods),
                _ => assert_eq!(p, 1000, "{}", s.name),
            }
        }
        // The injections lie 50 ticks apart, and the session runs past the last one.
        let nan = specs.iter().find(|s| s.name == "nan").unwrap();
        let Plan::Inject { at } = &nan.plan else {
            panic!("{:?}", nan.plan)
        };
        let seqs: Vec<u64> = at.iter().map(|(k, _)| *k).collect();
        let want: Vec<u64> = (0..12).map(|i| 100 + 50 * i).collect();
        assert_eq!(seqs, want);
        assert!(nan.cycles > 650 + 2, "{}", nan.cycles);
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
    fn only_the_rate_clauses_are_timing_clauses_and_their_results_say_so() {
        let timing: Vec<&str> = CLAUSES
            .iter()
            .filter(|c| c.timing)
            .map(|c| c.name)
            .collect();
        assert_eq!(timing, ["rate_and_jitter", "rate_without_commands"]);
        // Every evaluator marks its result like the clause list does, even on a failed
        // session (no samples at all).
        let opts = SuiteOptions {
            expect_rate_hz: 1000.0,
            rate_window_s: 2.0,
        };
        let records: Vec<SessionRecord> = CLAUSES
            .iter()
            .map(|c| c.session)
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .map(|name| SessionRecord {
                error: Some("did not start".to_owned()),
                ..SessionRecord::for_test(name)
            })
            .collect();
        let all: Vec<&Clause> = CLAUSES.iter().collect();
        let results = evaluate(&all, &records, &opts);
        assert_eq!(results.len(), CLAUSES.len());
        for (c, r) in CLAUSES.iter().zip(&results) {
            assert_eq!((r.name, r.timing), (c.name, c.timing));
            assert!(!r.pass, "{}", r.name);
        }
    }

    #[test]
    fn a_safety_variant_of_the_paper_scenario_round_trips_through_toml() {
        let mut s = Scenario::paper_two_link();
        s.safety.over_limit = OverLimit::Clamp;
        let dir =
            std::env::temp_dir().join(format!("arm-check-driver-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.toml");
        crate::session::write_scenario(&path, &s).unwrap();
        let back = Scenario::from_file(&path).unwrap();
        assert_eq!(back.safety.over_limit, OverLimit::Clamp);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
