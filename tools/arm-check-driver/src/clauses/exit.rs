//! The clauses about how a driver ends: `shutdown_sigint` / `shutdown_sigterm` (a clean
//! stop on a signal, its logs complete) and `refuses_wrong_contract_version` (a non-zero
//! exit naming the contract).

use nix::sys::signal::Signal;
use shared_types::CONTRACT_VERSION;

use super::result::ClauseResult;
use crate::record::SessionRecord;

/// `shutdown_sigint` / `shutdown_sigterm`: after the signal the driver publishes a last
/// sample with `FLAG_STOPPING`, exits 0 within 2 s, and leaves `driver.csv` with a header and
/// one row per completed cycle, and `driver_summary.json` with `cycles`.
pub fn shutdown(name: &'static str, rec: &SessionRecord, signal: Signal) -> ClauseResult {
    let limit = "FLAG_STOPPING sample, exit 0 within 2 s, driver.csv rows = summary cycles = \
                 cycles run";
    ClauseResult::new(name, limit).judged_on(rec, |r| judge_shutdown(r, rec, signal))
}

fn judge_shutdown(mut r: ClauseResult, rec: &SessionRecord, signal: Signal) -> ClauseResult {
    let Some((sig, t_sig)) = rec.signal else {
        return r.fail(format!(
            "{signal} not sent: the run ended at sample {} first",
            rec.ticks().last().map_or(0, |s| s.seq)
        ));
    };
    let stop_seen = rec
        .samples
        .iter()
        .any(|s| s.stopping() && s.t_receive_ns >= t_sig);
    let Some(exit) = &rec.exit else {
        return r.fail(format!("did not exit after {sig}"));
    };
    let exit_s = exit.t_exit_ns.saturating_sub(t_sig) as f64 / 1e9;
    let last_seq = rec.ticks().last().map_or(0, |s| s.seq);
    let cycles = rec.summary.as_ref().ok().map(|s| s.cycles);
    let mut problems = Vec::new();
    if !stop_seen {
        problems.push("no FLAG_STOPPING sample".to_owned());
    }
    if exit.code != Some(0) || exit.killed_by_checker {
        problems.push(exit.describe_with_killer());
    }
    if exit_s > 2.0 {
        problems.push(format!("exit took {exit_s:.3} s"));
    }
    if let Err(e) = &rec.summary {
        problems.push(e.clone());
    }
    match (&rec.csv_rows, cycles) {
        (Err(e), _) => problems.push(e.clone()),
        (Ok(rows), Some(c)) if *rows != c => {
            problems.push(format!("driver.csv has {rows} rows, summary cycles {c}"));
        }
        _ => {}
    }
    if let Some(c) = cycles.filter(|&c| c < last_seq || c > last_seq + 1) {
        problems.push(format!(
            "summary cycles {c}, but the last sample was {last_seq} (expected {last_seq} or {})",
            last_seq + 1
        ));
    }
    r.pass = problems.is_empty();
    r.measured = format!(
        "{} {exit_s:.3} s after {sig}, FLAG_STOPPING {}, driver.csv {} rows, summary cycles {}",
        exit.describe(),
        if stop_seen { "seen" } else { "missing" },
        rec.csv_rows.as_ref().map_or("?".to_owned(), u64::to_string),
        cycles.map_or("?".to_owned(), |c| c.to_string())
    );
    for p in problems {
        r.note(p);
    }
    r.values([("exit_s", exit_s)]);
    r
}

/// `text` without ANSI escape sequences (`ESC [ ... letter`).
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' && chars.peek() == Some(&'[') {
            chars.next();
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The driver's message about the contract: a log line that mentions "contract" (outside
/// the domain name), preferring error lines.
fn contract_message(log: &str, domain: &str) -> Option<String> {
    let lines: Vec<String> = strip_ansi(log)
        .lines()
        .map(|l| l.replace(domain, "").trim().to_owned())
        .filter(|l| l.to_ascii_lowercase().contains("contract"))
        .collect();
    let is_error = |l: &&String| l.to_ascii_lowercase().contains("error");
    lines
        .iter()
        .find(is_error)
        .or_else(|| lines.first())
        .cloned()
}

/// `refuses_wrong_contract_version`: a command stamped with another contract version makes
/// the driver exit non-zero within 2 s with a message containing "contract", without
/// applying it.
pub fn refuses_wrong_contract_version(rec: &SessionRecord) -> ClauseResult {
    let limit = "exit ≠ 0 within 2 s, message mentions \"contract\", command not applied";
    ClauseResult::new("refuses_wrong_contract_version", limit).judged_on(rec, |mut r| {
        let Some(bad) = rec
            .sent
            .iter()
            .find(|c| c.kind == crate::plan::CmdKind::BadContract)
        else {
            return r.fail("the run ended before the checker sent the bad command");
        };
        let Some(exit) = &rec.exit else {
            return r.fail("did not exit");
        };
        let dt = exit.t_exit_ns.saturating_sub(bad.t_sent_ns) as f64 / 1e9;
        let line = contract_message(&rec.driver_log, &rec.domain);
        let line = line.as_deref();
        let applied = rec
            .sample(bad.seq + 1)
            .is_some_and(|s| s.applied() == Some(bad.seq));
        r.pass = exit.code.is_some_and(|c| c != 0)
            && !exit.killed_by_checker
            && dt <= 2.0
            && line.is_some()
            && !applied;
        r.measured = format!(
            "{} {dt:.3} s after a v{} command; message: {}",
            exit.describe_with_killer(),
            CONTRACT_VERSION + 1,
            line.map_or("none mentions \"contract\"".to_owned(), |l| format!(
                "{l:?}"
            ))
        );
        if applied {
            r.note("the bad command was applied");
        }
        r.values([("exit_s", dt)]);
        r
    })
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::{good_run, sample, summary};
    use super::*;
    use crate::record::ExitInfo;
    use shared_types::{SensorSample, NO_COMMAND_SEQ};

    fn shutdown_run(code: i32, rows: u64, cycles: u64) -> SessionRecord {
        let mut r = good_run(300);
        r.signal = Some((Signal::SIGINT, r.samples[299].t_publish_ns - 1));
        let mut stop = sample(300, 0, NO_COMMAND_SEQ, 0.0, SensorSample::FLAG_STOPPING);
        stop.t_receive_ns = r.samples[299].t_publish_ns + 1_000_000;
        r.samples.push(stop);
        r.exit = Some(ExitInfo {
            code: Some(code),
            signal: None,
            t_exit_ns: r.samples[299].t_publish_ns + 5_000_000,
            killed_by_checker: false,
        });
        r.csv_rows = Ok(rows);
        r.summary = Ok(summary(cycles, None));
        r
    }

    #[test]
    fn shutdown_needs_exit_0_and_one_csv_row_per_cycle() {
        let c = shutdown(
            "shutdown_sigint",
            &shutdown_run(0, 300, 300),
            Signal::SIGINT,
        );
        assert!(c.pass, "{c:?}");
        assert!(!shutdown("s", &shutdown_run(1, 300, 300), Signal::SIGINT).pass);
        assert!(!shutdown("s", &shutdown_run(0, 299, 300), Signal::SIGINT).pass);
        assert!(!shutdown("s", &shutdown_run(0, 250, 250), Signal::SIGINT).pass);
        // No summary: not a clean stop either.
        let mut r = shutdown_run(0, 300, 300);
        r.summary = Err("driver_summary.json: No such file or directory".to_owned());
        let c = shutdown("s", &r, Signal::SIGINT);
        assert!(!c.pass && c.detail.contains("driver_summary.json"), "{c:?}");
    }

    #[test]
    fn the_contract_message_is_found_without_colours_and_the_domain_name() {
        let log = "\u{1b}[32mINFO\u{1b}[0m domain chk1-contract-x up\n\
                   \u{1b}[31mERROR\u{1b}[0m command speaks contract 2, expected 1\n";
        assert_eq!(
            contract_message(log, "chk1-contract-x").as_deref(),
            Some("ERROR command speaks contract 2, expected 1")
        );
        assert_eq!(contract_message("all fine\n", "d"), None);
    }
}
