//! The results table: our numbers next to the ones the paper reports in section 5.

use crate::summary::{safe_stop_time_s, Summary};

/// Paper, section 5: steady-state link error with NDO is below this [rad].
pub const PAPER_SS_ERROR_NDO_RAD: f64 = 0.02;
/// Paper, section 5: steady-state link error without NDO is below this [rad].
pub const PAPER_SS_ERROR_NO_NDO_RAD: f64 = 0.27;
/// Paper, eq. (40): the NDO is stable for c bigger than this (at 1 rad/s).
pub const PAPER_C_BOUND: f64 = 4.0;
/// Paper, section 5.2: the NDO gain used.
pub const PAPER_C: f64 = 10.0;
/// Paper, eq. (48): the LQR gain (rows = inputs, columns = states of eq. 41).
pub const PAPER_K: [[f64; 8]; 2] = [
    [-16.7, 45.6, 22.8, -47.2, 5.4, 2.2, 5.6, -2.5],
    [5.8, -6.9, -5.1, 9.6, 2.6, 0.7, -0.5, 2.9],
];
/// Eq. (48) is printed with one decimal: a deviation up to this is rounding.
pub const PAPER_K_ROUNDING: f64 = 0.1;

/// Largest |K_ij - K_paper,ij|, or `None` if `k` is not 2 x 8.
pub fn lqr_deviation_from_paper(k: &[Vec<f64>]) -> Option<f64> {
    if k.len() != 2 || k.iter().any(|row| row.len() != 8) {
        return None;
    }
    let dev = k
        .iter()
        .zip(&PAPER_K)
        .flat_map(|(ours, paper)| ours.iter().zip(paper).map(|(a, b)| (a - b).abs()))
        .fold(0.0f64, |m, d| if d.is_nan() { f64::NAN } else { m.max(d) });
    Some(dev)
}

/// A number for the table: 4 decimals in [1e-3, 1e5), else 3-digit scientific.
fn num(x: f64) -> String {
    if x.is_nan() {
        "NaN".into()
    } else if x.is_infinite() {
        if x > 0.0 { "inf" } else { "-inf" }.into()
    } else if x == 0.0 {
        "0".into()
    } else if (1e-3..1e5).contains(&x.abs()) {
        format!("{x:.4}")
    } else {
        format!("{x:.3e}")
    }
}

/// What the table shows instead of a control result for a run that did not complete cleanly
/// (its figures would be taken over samples after the stop); `None` for a clean run.
pub fn withheld(s: &Summary) -> Option<String> {
    if s.completed {
        return None;
    }
    Some(match &s.safe_stop {
        Some(st) => format!("— (safe stop at cycle {}: {})", st.cycle, st.fault),
        None if s.invalid_inputs.is_some_and(|i| i.any()) => "— (invalid input)".to_owned(),
        None => "— (run did not complete)".to_owned(),
    })
}

fn ms(ns: u64) -> String {
    format!("{:.1} ms", ns as f64 / 1e6)
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn pct(p: Option<f64>) -> String {
    p.map_or("-".into(), |p| format!("{p:.2}"))
}

fn yes_no(ok: bool) -> String {
    if ok { "yes" } else { "NO" }.into()
}

fn run_label(s: &Summary) -> String {
    let mut l = format!("{}, NDO {}", s.scenario, if s.ndo { "on" } else { "off" });
    if let Some(mode) = &s.mode {
        l.push_str(&format!(" [{mode}]"));
    }
    l
}

/// One table row: quantity, run, ours, paper, agrees.
type Row = [String; 5];

fn channel_name(i: usize, n: usize) -> String {
    if i < n {
        format!("link {}", i + 1)
    } else {
        format!("motor {}", i - n + 1)
    }
}

/// One row of the table.
fn row(q: String, run: String, ours: String, paper: &str, ok: String) -> Row {
    [q, run, ours, paper.to_string(), ok]
}

/// Builds the results table printed by the main job: one row per reported quantity and run,
/// with our value, the paper's and whether they agree. Design rows (gain bounds, c, LQR gain)
/// are printed once per scenario.
pub fn results_table(summaries: &[Summary]) -> String {
    render(&table_rows(summaries))
}

/// One arm's part of [`results_table_grouped`].
#[derive(Debug, Clone)]
pub struct ArmGroup {
    /// The arm's name.
    pub name: String,
    /// What its heading row says about it (domain, core, ...).
    pub heading: String,
    /// Rows of its own before its runs' (quantity, run, ours).
    pub rows: Vec<[String; 3]>,
    /// Its runs' summaries.
    pub summaries: Vec<Summary>,
}

/// The results table of several arms run together: a row group per arm (a heading row with
/// its name and [`ArmGroup::heading`], its own rows, then its runs' rows as
/// [`results_table`] has them), in one table with one set of column widths.
pub fn results_table_grouped(groups: &[ArmGroup]) -> String {
    let mut rows: Vec<Row> = Vec::new();
    for g in groups {
        rows.push(row(
            format!("── arm {} ──", g.name),
            g.heading.clone(),
            String::new(),
            "",
            String::new(),
        ));
        for [q, run, ours] in &g.rows {
            rows.push(row(
                q.clone(),
                run.clone(),
                ours.clone(),
                "-",
                String::new(),
            ));
        }
        rows.extend(table_rows(&g.summaries));
    }
    render(&rows)
}

fn table_rows(summaries: &[Summary]) -> Vec<Row> {
    let mut rows: Vec<Row> = Vec::new();
    steady_state_rows(summaries, &mut rows);
    design_rows(summaries, &mut rows);
    ndo_error_rows(summaries, &mut rows);
    for s in summaries.iter().filter(|s| s.mode.is_some()) {
        loop_rows(s, &mut rows);
        host_and_stop_rows(s, &mut rows);
    }
    for s in summaries {
        unapplied_rows(s, &mut rows);
    }
    rows
}

/// Live changes committed but never applied: one row each, so that none goes unseen.
fn unapplied_rows(s: &Summary, rows: &mut Vec<Row>) {
    for c in &s.param_unapplied {
        rows.push(row(
            format!("live change not applied (epoch {})", c.epoch),
            run_label(s),
            format!(
                "{} = {} at cycle {}: {}",
                c.name, c.value, c.at_cycle, c.reason
            ),
            "-",
            "-".into(),
        ));
    }
}

/// Steady-state errors: NDO runs first, then the others (as the paper lists them).
fn steady_state_rows(summaries: &[Summary], rows: &mut Vec<Row>) {
    for want_ndo in [true, false] {
        for s in summaries.iter().filter(|s| s.ndo == want_ndo) {
            let (limit, paper) = if s.ndo {
                (PAPER_SS_ERROR_NDO_RAD, "< 0.02")
            } else {
                (PAPER_SS_ERROR_NO_NDO_RAD, "< 0.27")
            };
            let withheld = withheld(s);
            for (i, e) in s.steady_state_error_rad.iter().enumerate() {
                let (ours, ok) = match &withheld {
                    Some(w) => (w.clone(), String::new()),
                    None => (num(*e), yes_no(*e < limit)),
                };
                rows.push(row(
                    format!("steady-state error link {} [rad]", i + 1),
                    run_label(s),
                    ours,
                    paper,
                    ok,
                ));
            }
        }
    }
}

/// Design quantities, once per scenario.
fn design_rows(summaries: &[Summary], rows: &mut Vec<Row>) {
    let mut seen: Vec<&str> = Vec::new();
    for s in summaries {
        if seen.contains(&s.scenario.as_str()) {
            continue;
        }
        seen.push(&s.scenario);
        let sc = s.scenario.clone();
        let near_paper_bound = (s.ndo_c_bound_paper - PAPER_C_BOUND).abs() <= 0.05 * PAPER_C_BOUND;
        rows.push(row(
            "NDO gain bound, paper formula (40)".into(),
            sc.clone(),
            num(s.ndo_c_bound_paper),
            "c > 4 (at 1 rad/s)",
            if s.n_links == 2 {
                yes_no(near_paper_bound)
            } else {
                String::new()
            },
        ));
        rows.push(row(
            "NDO gain bound, tight".into(),
            sc.clone(),
            num(s.ndo_c_bound_tight),
            "-",
            String::new(),
        ));
        rows.push(row(
            "NDO gain c used (> both bounds?)".into(),
            sc.clone(),
            num(s.ndo_c),
            "10",
            yes_no(s.ndo_c > s.ndo_c_bound_paper && s.ndo_c > s.ndo_c_bound_tight),
        ));
        if s.n_links == 2 {
            if let Some(dev) = lqr_deviation_from_paper(&s.lqr_gain) {
                rows.push(row(
                    "LQR gain K: max abs(K - K_eq48)".into(),
                    sc.clone(),
                    num(dev),
                    "0 (printed to 0.1)",
                    yes_no(dev <= PAPER_K_ROUNDING + 1e-9),
                ));
            }
        }
    }
}

/// NDO estimation error per channel.
fn ndo_error_rows(summaries: &[Summary], rows: &mut Vec<Row>) {
    for s in summaries {
        let withheld = withheld(s);
        for (i, e) in s.ndo_rms_error.iter().enumerate() {
            rows.push(row(
                format!("NDO RMS error {} [N m]", channel_name(i, s.n_links)),
                run_label(s),
                withheld.clone().unwrap_or_else(|| num(*e)),
                "Fig. 4-7 (plot only)",
                String::new(),
            ));
        }
    }
}

/// A multi-process run's loop: deadline misses, CPU and allocations per process, lost
/// samples, latency per path.
fn loop_rows(s: &Summary, rows: &mut Vec<Row>) {
    let mut add =
        |q: String, ours: String| rows.push(row(q, run_label(s), ours, "-", String::new()));
    if let Some(m) = s.deadline_misses {
        let host = s.deadline_misses_host.map_or(String::new(), |h| {
            format!(" ({h} on ticks the host started late)")
        });
        add("deadline misses".into(), format!("{m}{host}"));
    }
    for (name, p) in s.processes.iter().flatten() {
        add(
            format!("{name}: CPU [% of a core] / heap allocations in the loop"),
            format!("{:.1} / {}", p.cpu_pct, p.allocs_in_loop),
        );
    }
    if let Some(m) = s.lost_samples {
        add("lost samples".into(), m.to_string());
    }
    if let Some(i) = &s.invalid_inputs {
        add(
            "invalid inputs: sensor readings / estimator / controller / flagged commands".into(),
            format!(
                "{} / {} / {} / {}",
                i.sensor_readings, i.estimator, i.controller, i.flagged_commands
            ),
        );
    }
    for (path, l) in s.latency_ns.iter().flatten() {
        add(
            format!("latency {path} p50/p99/max [us]"),
            format!(
                "{:.1}/{:.1}/{:.1}",
                l.p50_ns as f64 / 1e3,
                l.p99_ns as f64 / 1e3,
                l.max_ns as f64 / 1e3
            ),
        );
    }
}

/// A multi-process run's host figures and its safe stop.
fn host_and_stop_rows(s: &Summary, rows: &mut Vec<Row>) {
    let mut add =
        |q: String, ours: String| rows.push(row(q, run_label(s), ours, "-", String::new()));
    if let Some(host) = &s.host {
        let h = &host.preflight;
        add(
            "host preflight: wake-up late p50/p99/p99.99/max [us]".into(),
            format!(
                "{}/{}/{}/{}",
                us(h.late_p50_ns),
                us(h.late_p99_ns),
                us(h.late_p9999_ns),
                us(h.late_max_ns)
            ),
        );
        add(
            "host steal, preflight / this run [%]".into(),
            format!("{} / {}", pct(h.steal_pct), pct(host.steal_pct_during_run)),
        );
    }
    let stop = match &s.safe_stop {
        None if s.completed => "none".into(),
        None => "none (run did not complete)".into(),
        // When and why, and how much of the wait the host took: a stall the host caused is
        // not a fault of the stack.
        Some(st) => format!(
            "{} at cycle {} (t = {:.3} s): {}; safe after {}, host stall {}",
            st.fault,
            st.cycle,
            safe_stop_time_s(st, s.rate_hz),
            st.detail,
            ms(st.time_to_safe_ns),
            ms(st.host_stall_ns)
        ),
    };
    add("safe stop".into(), stop);
}

/// `c` padded with spaces to `w` characters (by hand: `format!`'s width stops at 65,535).
fn pad(c: &str, w: usize) -> String {
    let mut s = c.to_owned();
    s.extend(std::iter::repeat_n(
        ' ',
        w.saturating_sub(c.chars().count()),
    ));
    s
}

fn render(rows: &[Row]) -> String {
    let head: Row = [
        "quantity".into(),
        "run".into(),
        "ours".into(),
        "paper".into(),
        "agrees".into(),
    ];
    let mut width = [0usize; 5];
    for r in std::iter::once(&head).chain(rows) {
        for (w, c) in width.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    let line = |r: &Row| -> String {
        let cells: Vec<String> = r.iter().zip(&width).map(|(c, w)| pad(c, *w)).collect();
        format!("| {} |\n", cells.join(" | "))
    };
    let mut out = line(&head);
    let sep: Vec<String> = width.iter().map(|w| "-".repeat(*w)).collect();
    out.push_str(&format!("|-{}-|\n", sep.join("-|-")));
    for r in rows {
        out.push_str(&line(r));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::summary::DesignInfo;

    fn summary(ndo: bool, sse: [f64; 2]) -> Summary {
        let run = arm_control::record::RunRecord {
            n: 2,
            rate_hz: 1000.0,
            ndo,
            reference: false,
            records: Vec::new(),
        };
        let design = DesignInfo {
            lqr_gain: vec![
                vec![-16.71, 45.6, 22.8, -47.2, 5.4, 2.2, 5.6, -2.5],
                vec![5.8, -6.9, -5.1, 9.6, 2.6, 0.7, -0.5, 2.93],
            ],
            observer_gain: vec![vec![0.0; 4]; 8],
            ndo_c: 10.0,
            ndo_c_bound_paper: 4.0,
            ndo_c_bound_tight: 2.5,
            setpoint_rad: vec![0.0, 0.0],
            warnings: vec![],
        };
        Summary {
            cycles: 20000,
            steady_state_error_rad: sse.to_vec(),
            ndo_rms_error: vec![0.125, 0.25, 0.5, 1.5],
            ..Summary::from_run(&run, "paper_two_link", &design)
        }
    }

    #[test]
    fn table_has_our_and_paper_numbers() {
        let t = results_table(&[summary(true, [0.0123, 0.0045]), summary(false, [0.2, 0.3])]);
        println!("{t}");
        for s in [
            "0.0123", "0.0045", "0.2000", "0.3000", "< 0.02", "< 0.27", "4.0000", "2.5000",
            "10.0000", "c > 4", "0.0300", "0.1250", "1.5000", "motor 2",
        ] {
            assert!(t.contains(s), "table lacks {s}:\n{t}");
        }
        // link 2 without NDO exceeds 0.27.
        let bad = t
            .lines()
            .find(|l| l.contains("link 2 [rad]") && l.contains("NDO off"))
            .unwrap();
        assert!(bad.contains("NO"));
        // Design rows once per scenario.
        assert_eq!(t.matches("LQR gain K").count(), 1);
        // All lines equally wide.
        let widths: Vec<usize> = t.lines().map(|l| l.chars().count()).collect();
        assert!(widths.windows(2).all(|w| w[0] == w[1]));
    }

    #[test]
    fn several_arms_get_a_row_group_each_in_one_table() {
        let a = vec![summary(true, [0.0123, 0.0045])];
        let b = vec![summary(true, [0.0321, 0.0054]), summary(false, [0.2, 0.3])];
        let group = |name: &str, heading: &str, summaries| ArmGroup {
            name: name.into(),
            heading: heading.into(),
            rows: vec![["tick grid".into(), "NDO on".into(), "on the grid".into()]],
            summaries,
        };
        let t = results_table_grouped(&[
            group("arm0", "domain arm0, core 0", a),
            group("arm1", "domain arm1, core 1", b),
        ]);
        let lines: Vec<&str> = t.lines().collect();
        let head = |name: &str| {
            lines
                .iter()
                .position(|l| l.contains(&format!("arm {name} ")))
        };
        let (h0, h1) = (head("arm0").unwrap(), head("arm1").unwrap());
        assert!(h0 < h1 && lines[h1].contains("domain arm1, core 1"), "{t}");
        // Each arm's own figures sit in its group, and each group has its design rows.
        let pos = |needle: &str| lines.iter().position(|l| l.contains(needle)).unwrap();
        assert!(pos("0.0123") > h0 && pos("0.0123") < h1, "{t}");
        assert!(pos("0.0321") > h1, "{t}");
        assert_eq!(t.matches("LQR gain K").count(), 2);
        assert_eq!(t.matches("on the grid").count(), 2);
        let widths: Vec<usize> = lines.iter().map(|l| l.chars().count()).collect();
        assert!(widths.windows(2).all(|w| w[0] == w[1]), "{t}");
    }

    #[test]
    fn lqr_deviation() {
        let k: Vec<Vec<f64>> = PAPER_K.iter().map(|r| r.to_vec()).collect();
        assert_eq!(lqr_deviation_from_paper(&k), Some(0.0));
        assert_eq!(lqr_deviation_from_paper(&k[..1]), None);
    }

    #[test]
    fn multi_process_rows() {
        let mut s = summary(true, [0.01, 0.01]);
        s.mode = Some("multi_process".into());
        s.deadline_misses = Some(3);
        s.latency_ns = Some(
            [(
                "loop".to_string(),
                crate::summary::LatencySummary {
                    p50_ns: 12_000,
                    p99_ns: 40_500,
                    max_ns: 90_000,
                    ..Default::default()
                },
            )]
            .into(),
        );
        s.processes = Some([("driver".to_string(), crate::summary::example_loop_cost())].into());
        let t = results_table(&[s]);
        assert!(t.contains("12.0/40.5/90.0"));
        assert!(t.contains("driver: CPU [% of a core] / heap allocations in the loop"));
        assert!(t.contains("12.5 / 3"));
        assert!(t.contains("deadline misses"));
        assert!(t.contains("| none"));
    }

    #[test]
    fn a_safe_stopped_run_shows_no_control_result() {
        let mut s = summary(false, [0.9, 1.1]);
        s.mode = Some("realtime".into());
        s.safe_stop = Some(crate::summary::example_stale_stop());
        s.withhold_control_result(None);
        s.host = Some(crate::summary::Host::example());
        let clean = summary(true, [0.0123, 0.0045]);
        let t = results_table(&[clean, s]);
        println!("{t}");
        let cells = |l: &str| -> Vec<String> {
            l.split('|')
                .map(|c| c.trim().to_owned())
                .collect::<Vec<_>>()[1..6]
                .to_vec()
        };
        let rows: Vec<Vec<String>> = t.lines().skip(2).map(cells).collect();
        let of = |q: &str, ndo: &str| -> Vec<&Vec<String>> {
            rows.iter()
                .filter(|r| r[0].starts_with(q) && r[1].contains(ndo))
                .collect()
        };
        let withheld = "— (safe stop at cycle 9634: stale_command)";
        // Steady state and NDO rows of the stopped run: no number, no verdict.
        let sse = of("steady-state error", "NDO off");
        assert_eq!(sse.len(), 2);
        for r in &sse {
            assert_eq!(r[2], withheld, "{r:?}");
            assert_eq!(r[4], "", "{r:?}");
        }
        let rms = of("NDO RMS error", "NDO off");
        assert_eq!(rms.len(), 4);
        assert!(rms.iter().all(|r| r[2] == withheld), "{rms:?}");
        // The clean run keeps its numbers and verdicts.
        let ok = of("steady-state error link 1", "NDO on");
        assert_eq!((ok[0][2].as_str(), ok[0][4].as_str()), ("0.0123", "yes"));
        // When, why and the host stall.
        let stop = of("safe stop", "NDO off");
        assert_eq!(
            stop[0][2],
            "stale_command at cycle 9634 (t = 9.634 s): no fresh valid torque command for 2 \
             periods; safe after 22.4 ms, host stall 20.3 ms"
        );
        let host = of("host preflight", "NDO off");
        assert_eq!(host[0][2], "52.0/180.0/9200.0/21000.0");
        assert_eq!(of("host steal", "NDO off")[0][2], "0.50 / -");
        let widths: Vec<usize> = t.lines().map(|l| l.chars().count()).collect();
        assert!(widths.windows(2).all(|w| w[0] == w[1]));

        // A run whose process failed, without a safe stop.
        let mut f = summary(true, [0.01, 0.01]);
        f.mode = Some("realtime".into());
        f.withhold_control_result(Some("run did not complete"));
        let t = results_table(&[f]);
        let sse: Vec<Vec<String>> = t
            .lines()
            .filter(|l| l.contains("steady-state error"))
            .map(cells)
            .collect();
        assert_eq!(sse.len(), 2);
        for r in &sse {
            assert_eq!(
                (r[2].as_str(), r[4].as_str()),
                ("— (run did not complete)", "")
            );
        }
        assert!(t.contains("| none (run did not complete)"), "{t}");
    }

    #[test]
    fn invalid_inputs_have_their_row_and_withhold_the_result() {
        let mut s = summary(true, [0.01, 0.01]);
        s.mode = Some("lockstep".into());
        s.invalid_inputs = Some(crate::summary::InvalidInputs {
            sensor_readings: 0,
            estimator: 7,
            controller: 7,
            flagged_commands: 7,
            other_stages: 0,
        });
        s.withhold_control_result(Some("7 invalid inputs"));
        let t = results_table(&[s]);
        let row = t
            .lines()
            .find(|l| l.contains("invalid inputs: sensor readings"))
            .unwrap_or_else(|| panic!("no invalid-inputs row:\n{t}"));
        assert!(row.contains("| 0 / 7 / 7 / 7 "), "{row}");
        assert!(t.contains("— (invalid input)"), "{t}");
    }

    #[test]
    fn a_name_wider_than_formats_width_limit_does_not_panic() {
        let mut s = summary(true, [0.01, 0.01]);
        s.scenario = "n".repeat(70_000);
        let t = results_table(&[s]);
        let widths: Vec<usize> = t.lines().map(|l| l.chars().count()).collect();
        assert!(widths[0] > 70_000 && widths.windows(2).all(|w| w[0] == w[1]));
    }
}
