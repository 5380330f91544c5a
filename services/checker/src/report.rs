//! The results: a Markdown table for stdout and a JSON document for `--json`.

use serde::Serialize;

use crate::clauses::ClauseResult;
use crate::session::{ExitInfo, SessionRecord};

/// What one session did, for the JSON report.
#[derive(Debug, Clone, Serialize)]
pub struct SessionSummary {
    /// Session name.
    pub name: String,
    /// iceoryx2 domain.
    pub domain: String,
    /// The driver's log directory (config, driver.log, plant.csv, plant_summary.json).
    pub dir: String,
    /// `--cycles` given to the driver.
    pub cycles: u64,
    /// Sensor samples received.
    pub samples: usize,
    /// Torque commands sent.
    pub commands: usize,
    /// How the driver ended.
    pub exit: Option<ExitInfo>,
    /// A failure of the session itself.
    pub error: Option<String>,
    /// Wall time [s].
    pub wall_s: f64,
    /// Earlier attempts that were spoiled (host stall during the warm-up), and why.
    pub retried: Vec<String>,
}

impl From<&SessionRecord> for SessionSummary {
    fn from(r: &SessionRecord) -> Self {
        Self {
            name: r.name.to_owned(),
            domain: r.domain.clone(),
            dir: r.dir.display().to_string(),
            cycles: r.cycles,
            samples: r.samples.len(),
            commands: r.sent.len(),
            exit: r.exit.clone(),
            error: r.error.clone(),
            wall_s: r.wall_s,
            retried: r.retried.clone(),
        }
    }
}

/// The whole run, as written by `--json`.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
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
    /// Rate the driver had to keep [Hz].
    pub expected_rate_hz: f64,
    /// Contract version the checker speaks.
    pub contract_version: u32,
    /// Every clause checked passed.
    pub all_pass: bool,
    /// Clauses passed.
    pub passed: usize,
    /// Clauses failed.
    pub failed: usize,
    /// Wall time of the check [s].
    pub wall_s: f64,
    /// Where the session directories are (removed after an all-pass run unless kept).
    pub work_dir: String,
    /// One entry per clause, in report order.
    pub clauses: Vec<ClauseResult>,
    /// One entry per session.
    pub sessions: Vec<SessionSummary>,
}

fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The clause table (Markdown), followed by the details of the failed clauses.
pub fn table(results: &[ClauseResult]) -> String {
    let mut out = String::from("| clause | result | measured | limit |\n|---|---|---|---|\n");
    for r in results {
        out.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            r.name,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_has_one_row_per_clause_and_details_for_failures() {
        let mut ok = ClauseResult {
            name: "a",
            pass: true,
            measured: "1 | 2".into(),
            limit: "x".into(),
            detail: String::new(),
            sessions: vec!["s".into()],
            values: Default::default(),
        };
        let mut bad = ok.clone();
        bad.name = "b";
        bad.pass = false;
        bad.detail = "why".into();
        ok.detail = "not shown".into();
        let t = table(&[ok, bad]);
        assert!(t.contains("| a | PASS | 1 \\| 2 | x |"), "{t}");
        assert!(t.contains("| b | FAIL |"), "{t}");
        assert!(t.contains("FAIL b [s]: why"), "{t}");
        assert!(!t.contains("not shown"));
    }
}
