//! The results: a Markdown table for stdout and a JSON document for `--json`.

use serde::Serialize;

use crate::clauses::ClauseResult;
use crate::record::SessionRecord;

/// The whole run, as written by `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct Report<'a> {
    /// The driver as given (`sim`, `udp`, or a path).
    pub driver: String,
    /// The executable run.
    pub driver_executable: String,
    /// Extra driver arguments.
    pub driver_args: Vec<String>,
    /// Extra robot emulator arguments (`--driver udp`).
    pub robot_args: Vec<String>,
    /// Scenario file given (None: the built-in paper scenario).
    pub config: Option<String>,
    /// Rate the driver had to keep \[Hz\].
    pub expected_rate_hz: f64,
    /// Contract version the checker speaks.
    pub contract_version: u32,
    /// Every clause checked passed.
    pub all_pass: bool,
    /// Every behavioural clause (not a timing clause) checked passed.
    pub behaviour_pass: bool,
    /// Whether the timing clauses counted for the exit status (`--timing judge`) or were
    /// only measured and reported (`--timing report`).
    pub timing_judged: bool,
    /// Clauses passed.
    pub passed: usize,
    /// Clauses failed.
    pub failed: usize,
    /// Wall time of the check \[s\].
    pub wall_s: f64,
    /// Where the session directories are (removed after an all-pass run unless kept).
    pub work_dir: String,
    /// One entry per clause, in report order.
    pub clauses: Vec<ClauseResult>,
    /// One entry per session (see [`SessionRecord`] for what of it).
    pub sessions: &'a [SessionRecord],
}

fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The clause table (Markdown), followed by the details of the failed clauses.
pub fn table(results: &[ClauseResult]) -> String {
    let mut out =
        String::from("| clause | kind | result | measured | limit |\n|---|---|---|---|---|\n");
    for r in results {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            r.name,
            if r.timing { "timing" } else { "behaviour" },
            if r.pass { "PASS" } else { "FAIL" },
            cell(&r.measured),
            cell(&r.limit)
        ));
    }
    let failed: Vec<&ClauseResult> = results.iter().filter(|r| !r.pass).collect();
    if !failed.is_empty() {
        out.push('\n');
        for r in failed {
            out.push_str(&format!(
                "FAIL {} [{}]: {}\n",
                r.name,
                r.sessions.join(", "),
                if r.detail.is_empty() {
                    &r.measured
                } else {
                    &r.detail
                }
            ));
        }
    }
    out
}

/// Whether a run with these results passes: every clause, or with the timing clauses only
/// reported (`timing_judged` false), every behavioural one. A run that checked nothing
/// does not pass.
pub fn passes(results: &[ClauseResult], timing_judged: bool) -> bool {
    !results.is_empty()
        && results
            .iter()
            .all(|r| r.pass || (r.timing && !timing_judged))
}

/// What the timing clauses among `results` were measured against: the host's steal during
/// each of their sessions, and whether they counted for the exit status. Empty without
/// timing clauses.
pub fn timing_note(results: &[ClauseResult], sessions: &[SessionRecord], judged: bool) -> String {
    let timing: Vec<&ClauseResult> = results.iter().filter(|r| r.timing).collect();
    if timing.is_empty() {
        return String::new();
    }
    let mut out = format!(
        "\nTiming clauses ({}) measure how the host scheduled the driver as much as the driver; \
         judge them against the host's jitter (on a VM, a vCPU the host takes away for 20 ms is \
         a 20 ms period however good the driver). {}\n",
        timing.iter().map(|r| r.name).collect::<Vec<_>>().join(", "),
        if judged {
            "They count for the exit status (--timing judge)."
        } else {
            "They do not count for the exit status (--timing report)."
        }
    );
    let mut seen = Vec::new();
    for r in &timing {
        for name in &r.sessions {
            if seen.contains(name) {
                continue;
            }
            seen.push(name.clone());
            if let Some(s) = sessions.iter().find(|s| s.name == name.as_str()) {
                out.push_str(&format!(
                    "  session {name}: host steal {} over {:.2} s\n",
                    s.host_steal_ms
                        .map_or("unknown".to_owned(), |ms| format!("{ms:.0} ms")),
                    s.wall_s
                ));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A behavioural clause's result that passed, with nothing measured.
    fn passed(name: &'static str) -> ClauseResult {
        ClauseResult {
            name,
            pass: true,
            timing: false,
            measured: String::new(),
            limit: String::new(),
            detail: String::new(),
            sessions: vec![],
            values: Default::default(),
        }
    }

    #[test]
    fn table_has_one_row_per_clause_and_details_for_failures() {
        let mut ok = ClauseResult {
            measured: "1 | 2".into(),
            limit: "x".into(),
            sessions: vec!["s".into()],
            ..passed("a")
        };
        let mut bad = ok.clone();
        bad.name = "b";
        bad.pass = false;
        bad.detail = "why".into();
        ok.detail = "not shown".into();
        let mut rate = bad.clone();
        rate.name = "r";
        rate.timing = true;
        rate.sessions = vec!["nominal".into()];
        let t = table(&[ok, bad, rate.clone()]);
        assert!(t.contains("| a | behaviour | PASS | 1 \\| 2 | x |"), "{t}");
        assert!(t.contains("| b | behaviour | FAIL |"), "{t}");
        assert!(t.contains("| r | timing | FAIL |"), "{t}");
        assert!(t.contains("FAIL b [s]: why"), "{t}");
        assert!(!t.contains("not shown"));
        let nominal = SessionRecord {
            wall_s: 2.5,
            host_steal_ms: Some(30.0),
            ..SessionRecord::for_test("nominal")
        };
        let note = timing_note(&[rate], &[nominal], false);
        assert!(note.contains("Timing clauses (r)"), "{note}");
        assert!(note.contains("--timing report"), "{note}");
        assert!(
            note.contains("session nominal: host steal 30 ms over 2.50 s"),
            "{note}"
        );
        assert_eq!(timing_note(&[], &[], true), "");
    }

    #[test]
    fn a_failed_timing_clause_fails_the_run_only_when_judged() {
        let mut behaviour = passed("b");
        let mut rate = behaviour.clone();
        rate.timing = true;
        rate.pass = false;
        assert!(!passes(&[behaviour.clone(), rate.clone()], true));
        assert!(passes(&[behaviour.clone(), rate.clone()], false));
        behaviour.pass = false;
        assert!(!passes(&[behaviour, rate.clone()], false));
        assert!(!passes(&[], false));
        rate.pass = true;
        assert!(passes(&[rate], true));
    }
}
