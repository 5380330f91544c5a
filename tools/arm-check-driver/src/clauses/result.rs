//! [`ClauseResult`], the outcome of one clause, and the steps every clause takes to build it:
//! start it with its limit, give up with the session's failure when the session itself
//! failed, record figures, note facts, and count violations noting only the first.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::record::SessionRecord;

/// Outcome of one clause.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClauseResult {
    /// Clause name (`rate_and_jitter`, ...).
    pub name: &'static str,
    /// Passed.
    pub pass: bool,
    /// A timing clause (rate, jitter; see [`crate::suite::Clause::timing`]): measured and
    /// reported, judged by a person against the host's jitter.
    pub timing: bool,
    /// The measured figure, in words with units.
    pub measured: String,
    /// What it had to be.
    pub limit: String,
    /// Further facts: first violation, excluded samples, session failures.
    pub detail: String,
    /// Session(s) the clause was judged on.
    pub sessions: Vec<String>,
    /// Machine-readable figures (ns, counts).
    pub values: BTreeMap<String, f64>,
}

impl ClauseResult {
    /// A failed result of clause `name` with its `limit`, not yet judged on any session.
    pub(super) fn new(name: &'static str, limit: impl Into<String>) -> Self {
        Self {
            name,
            pass: false,
            timing: false,
            measured: String::new(),
            limit: limit.into(),
            detail: String::new(),
            sessions: Vec::new(),
            values: BTreeMap::new(),
        }
    }

    /// Marks it a timing clause.
    pub(super) fn timing(mut self) -> Self {
        self.timing = true;
        self
    }

    /// Judges the clause on `rec` with `judge`, or, if the session itself failed, fails it
    /// with the session's failure (nothing to judge).
    pub(super) fn judged_on(
        mut self,
        rec: &SessionRecord,
        judge: impl FnOnce(Self) -> Self,
    ) -> Self {
        self.sessions.push(rec.name.to_owned());
        if rec.error.is_none() {
            return judge(self);
        }
        let note = rec.failure_note();
        let mut r = self.fail("session failed");
        r.note(note);
        r
    }

    /// Records machine-readable figures.
    pub(super) fn values<const N: usize>(&mut self, figures: [(&str, f64); N]) {
        for (key, v) in figures {
            self.values.insert(key.to_owned(), v);
        }
    }

    /// Appends a fact to [`detail`](Self::detail).
    pub fn note(&mut self, text: impl AsRef<str>) {
        if !self.detail.is_empty() {
            self.detail.push_str("; ");
        }
        self.detail.push_str(text.as_ref());
    }

    /// Counts a violation in `count`, noting the first one only (`what` is not evaluated
    /// for the others).
    pub(super) fn first(&mut self, count: &mut u64, what: impl FnOnce() -> String) {
        *count += 1;
        if *count == 1 {
            self.note(what());
        }
    }

    /// Fails it with this measured figure.
    pub(super) fn fail(mut self, measured: impl Into<String>) -> Self {
        self.pass = false;
        self.measured = measured.into();
        self
    }
}

/// `x` ns as milliseconds with 3 decimals.
pub(super) fn ms(ns: f64) -> String {
    format!("{:.3} ms", ns / 1e6)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_session_fails_the_clause_without_judging_it() {
        let rec = SessionRecord {
            error: Some("did not start".to_owned()),
            ..SessionRecord::for_test("nominal")
        };
        let r = ClauseResult::new("c", "l").judged_on(&rec, |mut r| {
            r.pass = true;
            r
        });
        assert!(!r.pass);
        assert_eq!(r.measured, "session failed");
        assert!(r.detail.starts_with("did not start"), "{r:?}");
        assert_eq!(r.sessions, ["nominal"]);
    }

    #[test]
    fn only_the_first_violation_is_noted() {
        let mut r = ClauseResult::new("c", "l");
        let mut bad = 0;
        for k in 0..3 {
            r.first(&mut bad, || format!("violation {k}"));
        }
        assert_eq!(bad, 3);
        assert_eq!(r.detail, "violation 0");
    }
}
