//! How a run ended, what that does to its summary (a run that did not end cleanly gets no
//! control result), and the launcher's exit code over all runs.

use arm_report::summary::Summary;

/// How a run ended, for the exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// Completed, no safe stop.
    Clean,
    /// Every process exited normally, but the arm ended in its safe state.
    SafeStop,
    /// Every process exited normally, but the run did not complete (the driver stopped
    /// early or wrote no summary).
    Incomplete,
    /// Every process exited normally and the arm never entered its safe state, but a
    /// process found an input invalid (`invalid_inputs` of the summary).
    InvalidInput,
    /// A process failed.
    Failed,
    /// Ctrl-C / SIGTERM.
    Interrupted,
}

impl RunEnd {
    /// Whether the runs after this one are skipped: a safe stop leaves the processes
    /// healthy, so the next setting still runs; a failure or an interrupt does not.
    pub const fn stops_the_sequence(self) -> bool {
        matches!(self, RunEnd::Failed | RunEnd::Interrupted)
    }
}

/// The exit code of a sequence of runs: the worst outcome wins (interrupt, failure, safe
/// stop, in that order); 0 only when every run was clean.
pub fn exit_code(ends: &[RunEnd]) -> i32 {
    // (severity, code)
    let graded = |e: &RunEnd| match e {
        RunEnd::Clean => (0, 0),
        RunEnd::SafeStop | RunEnd::InvalidInput => (1, 3),
        RunEnd::Incomplete | RunEnd::Failed => (2, 1),
        RunEnd::Interrupted => (3, 130),
    };
    ends.iter().map(graded).max().map_or(0, |(_, code)| code)
}

/// How a multi-process run ended: `failed` (set when a process failed or the user
/// interrupted) wins; else a safe stop; else whether the driver completed its run.
pub fn run_end(failed: Option<RunEnd>, s: &Summary, driver_done: &Result<(), String>) -> RunEnd {
    failed.unwrap_or(if s.safe_stop.is_some() {
        RunEnd::SafeStop
    } else if driver_done.is_err() {
        RunEnd::Incomplete
    } else if s.invalid_inputs.is_some_and(|i| i.any()) {
        RunEnd::InvalidInput
    } else {
        RunEnd::Clean
    })
}

/// Figures over samples after a safe stop (or of a run cut short) describe the safe action
/// or a fragment, not the controller: withholds them, saying why (`failure`: the
/// supervisor's message, `driver_done`: whether the driver completed).
pub fn withhold_unless_clean(
    s: &mut Summary,
    end: RunEnd,
    driver_done: Result<(), String>,
    failure: Option<&str>,
) {
    match end {
        RunEnd::Clean => {}
        RunEnd::SafeStop => s.withhold_control_result(None),
        RunEnd::InvalidInput => {
            let what = s.invalid_inputs.unwrap_or_default().describe();
            s.withhold_control_result(Some(&format!("invalid inputs ({what})")));
        }
        RunEnd::Incomplete => {
            let why = driver_done.err().unwrap_or_default();
            s.withhold_control_result(Some(&format!("run did not complete ({why})")));
        }
        RunEnd::Failed | RunEnd::Interrupted => {
            let first = failure.and_then(|m| m.lines().next());
            let why = first.unwrap_or("").trim_end_matches(':');
            s.withhold_control_result(Some(&format!("run did not complete ({why})")));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arm_report::summary::DesignInfo;

    #[test]
    fn exit_code_is_the_worst_run_end() {
        use RunEnd::*;
        assert_eq!(exit_code(&[]), 0);
        assert_eq!(exit_code(&[Clean, Clean]), 0);
        assert_eq!(exit_code(&[Clean, SafeStop]), 3);
        assert_eq!(exit_code(&[InvalidInput, Clean]), 3);
        assert!(!InvalidInput.stops_the_sequence());
        assert_eq!(exit_code(&[SafeStop, Clean]), 3);
        assert_eq!(exit_code(&[Incomplete, SafeStop]), 1);
        assert_eq!(exit_code(&[SafeStop, Failed]), 1);
        assert_eq!(exit_code(&[Failed, Interrupted]), 130);
        assert_eq!(exit_code(&[SafeStop, Interrupted]), 130);
        assert!(Failed.stops_the_sequence() && Interrupted.stops_the_sequence());
        assert!(!SafeStop.stops_the_sequence() && !Incomplete.stops_the_sequence());
    }

    #[test]
    fn a_run_that_did_not_end_cleanly_says_why_and_has_no_control_result() {
        let run = arm_control::record::RunRecord {
            n: 2,
            rate_hz: 1000.0,
            ndo: true,
            reference: false,
            records: vec![Default::default(); 10],
        };
        let s = Summary::from_run(&run, "x", &DesignInfo::default());
        let stopped = Err("the driver stopped: command_stall".to_owned());
        assert_eq!(run_end(None, &s, &Ok(())), RunEnd::Clean);
        assert_eq!(run_end(None, &s, &stopped), RunEnd::Incomplete);
        assert_eq!(
            run_end(Some(RunEnd::Interrupted), &s, &Ok(())),
            RunEnd::Interrupted
        );

        let mut invalid = s.clone();
        invalid.invalid_inputs = Some(arm_report::summary::InvalidInputs {
            estimator: 3,
            ..Default::default()
        });
        assert_eq!(run_end(None, &invalid, &Ok(())), RunEnd::InvalidInput);
        withhold_unless_clean(&mut invalid, RunEnd::InvalidInput, Ok(()), None);
        assert!(!invalid.completed);
        assert_eq!(
            invalid.warnings.last().unwrap(),
            "invalid inputs (sensor readings 0, estimator 3, controller 0, flagged commands 0): \
             no control result"
        );
        invalid.invalid_inputs = Some(Default::default());
        assert_eq!(run_end(None, &invalid, &Ok(())), RunEnd::Clean);

        let mut clean = s.clone();
        withhold_unless_clean(&mut clean, RunEnd::Clean, Ok(()), None);
        assert!(clean.completed);
        let mut inc = s.clone();
        withhold_unless_clean(&mut inc, RunEnd::Incomplete, stopped, None);
        assert!(!inc.completed);
        assert_eq!(
            inc.warnings.last().unwrap(),
            "run did not complete (the driver stopped: command_stall): no control result"
        );
        let mut failed = s.clone();
        let msg = "controller failed (exit status: 1):\n    tail";
        withhold_unless_clean(&mut failed, RunEnd::Failed, Ok(()), Some(msg));
        assert_eq!(
            failed.warnings.last().unwrap(),
            "run did not complete (controller failed (exit status: 1)): no control result"
        );
    }
}
