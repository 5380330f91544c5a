//! The experiment's report: ratios to the futex variant and its Markdown table.

use std::fmt::Write as _;

use bench::report::{div, pct, ratio_s, sci, us};
use bench::run::{names, Ratio, Report, Run};

/// Key in `ratio_to` of a floor entry (and of the loop) for "/ the futex variant at the same
/// rate, same run".
pub const VS_FUTEX: &str = "wake_floor/futex";

/// The floor's paced rate.
const RATE_HZ: f64 = 1000.0;

fn floor_entry<'a>(runs: &'a [Run], variant: &str, rate: Option<f64>) -> Option<&'a Run> {
    runs.iter()
        .rev()
        .find(|r| r.name == names::OLD_WAKE_FLOOR && r.strategy == variant && r.same_rate(rate))
}

/// The loop the floor is compared with: the launcher's default strategy at 1 kHz on core 0,
/// n = 2 (the `default` one first).
fn loop_entry(rep: &Report) -> Option<&Run> {
    let ds = rep.launcher_default.get("strategy").map(String::as_str);
    let mut c: Vec<&Run> = rep
        .runs
        .iter()
        .filter(|r| {
            r.name == names::LOOP
                && r.placement == "same-core"
                && r.n_links == Some(2)
                && r.same_rate(Some(RATE_HZ))
                && (r.default || Some(r.strategy.as_str()) == ds)
        })
        .collect();
    c.sort_by_key(|r| !r.default);
    c.first().copied()
}

fn vs(a: &Run, b: &Run) -> Ratio {
    Ratio {
        p50: div(a.p50_ns, b.p50_ns),
        p99: div(a.p99_ns, b.p99_ns),
        p9999: div(a.p9999_ns, b.p9999_ns),
        deadline_miss: None,
        cpu: match (a.cpu_pct, b.cpu_pct) {
            (Some(x), Some(y)) if y > 0.0 => Some(x / y),
            _ => None,
        },
    }
}

/// Sets `ratio_to[VS_FUTEX]` of every floor entry and of the loop it is compared with.
pub fn ratios(rep: &mut Report) {
    let snapshot = rep.runs.clone();
    let loop_idx = loop_entry(rep).and_then(|l| rep.runs.iter().position(|r| std::ptr::eq(r, l)));
    for (i, r) in rep.runs.iter_mut().enumerate() {
        let is_floor = r.name == names::OLD_WAKE_FLOOR;
        if !is_floor && Some(i) != loop_idx {
            continue;
        }
        if let Some(f) = floor_entry(&snapshot, "futex", r.rate_hz) {
            if f.p50_ns.is_some() {
                let ratio = vs(r, f);
                r.ratio_to.insert(VS_FUTEX.to_owned(), ratio);
            }
        }
    }
}

fn failed(r: &Run) -> bool {
    r.extra.get("failed").and_then(|v| v.as_bool()) == Some(true) || r.timed_out
}

fn stats3(r: Option<&Run>) -> String {
    match r {
        Some(r) if !failed(r) || r.p50_ns.is_some() => {
            format!("{} | {} | {}", us(r.p50_ns), us(r.p99_ns), us(r.p9999_ns))
        }
        Some(_) => "**failed** | – | –".to_owned(),
        None => "– | – | –".to_owned(),
    }
}

fn syscalls(r: Option<&Run>) -> (String, String) {
    let Some(r) = r else {
        return ("–".into(), "–".into());
    };
    let total = r
        .extra
        .get("syscalls_per_hop")
        .and_then(|v| v.as_f64())
        .map_or("n/a".into(), |v| format!("{v:.2}"));
    let top = r
        .extra
        .get("syscalls_top")
        .and_then(|v| v.as_array())
        .map(|a| {
            a.iter()
                .filter_map(|e| {
                    Some(format!(
                        "{} {:.2}",
                        e.get("syscall")?.as_str()?,
                        e.get("per_hop")?.as_f64()?
                    ))
                })
                .collect::<Vec<_>>()
                .join(", ")
        })
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "n/a".into());
    (total, top)
}

/// A failed or warned entry's warnings, without the roles' log tails when a role said what
/// went wrong.
fn note(r: &Run) -> String {
    if r.warnings.is_empty() {
        return "timed out".to_owned();
    }
    let said: Vec<&str> = r
        .warnings
        .iter()
        .map(String::as_str)
        .filter(|w| !w.contains("wrote no result"))
        .collect();
    let shown = if said.is_empty() {
        r.warnings.iter().map(String::as_str).collect()
    } else {
        said
    };
    shown.join("; ").chars().take(700).collect()
}

fn ratio_cell(paced: Option<&Run>, unpaced: Option<&Run>) -> String {
    let get = |r: Option<&Run>| r.and_then(|r| r.ratio_to.get(VS_FUTEX)).and_then(|x| x.p50);
    format!("{} / {}", ratio_s(get(paced)), ratio_s(get(unpaced)))
}

/// The report as Markdown: a title, the machine, the table.
pub fn markdown(rep: &Report) -> String {
    let m = &rep.machine;
    let mut s = format!(
        "# wake-floor results\n\n{} × {}, kernel {}, {} build{}.\n",
        m.cores,
        m.cpu_model,
        m.kernel,
        m.build_profile,
        m.git_commit
            .as_deref()
            .map_or(String::new(), |c| format!(" of {}", &c[..c.len().min(12)]))
    );
    section(rep, &mut s);
    s
}

/// The section "Wake-path floor", if the report has floor entries.
pub fn section(rep: &Report, s: &mut String) {
    let mut variants: Vec<&str> = Vec::new();
    for r in rep.runs.iter().filter(|r| r.name == names::OLD_WAKE_FLOOR) {
        if !variants.contains(&r.strategy.as_str()) {
            variants.push(&r.strategy);
        }
    }
    if variants.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        "\n## Wake-path floor (same run, three processes on core 0)\n"
    );
    let _ = writeln!(
        s,
        "A → B → C → A forwarding one sample per hop (1 KiB `#[repr(C)]` payload; the reused rings `uds`, `ix2-doorbell`, `ix2-event-select` carry the loop's payloads, 336–1088 B). Latency = round trip at A in µs. 1 kHz: SCHED_FIFO stepped like the loop (A base + 2, C base + 1, B base); unpaced: ordinary scheduling, next sample as soon as the answer is back. CPU = the three processes at 1 kHz, % of one core. Syscalls per hop: `strace -f -c` of the three processes unpaced, (calls(3000 cycles) − calls(1000)) / (3 × 2000). p50 vs futex: this row's p50 / the futex row's, at 1 kHz / unpaced.\n"
    );
    let _ = writeln!(s, "| variant | what wakes the receiver | 1 kHz p50 | p99 | p99.99 | max | strict miss | CPU % | unpaced p50 | p99 | p99.99 | syscalls/hop | top 3 syscalls/hop | p50 vs futex |");
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let mut notes = Vec::new();
    for v in &variants {
        let paced = floor_entry(&rep.runs, v, Some(RATE_HZ));
        let unpaced = floor_entry(&rep.runs, v, None);
        let (total, top) = syscalls(unpaced);
        let wake = paced
            .or(unpaced)
            .and_then(|r| r.extra.get("wake"))
            .and_then(|w| w.as_str())
            .unwrap_or("");
        let _ = writeln!(
            s,
            "| {v} | {wake} | {} | {} | {} | {} | {} | {total} | {top} | {} |",
            stats3(paced),
            us(paced.and_then(|r| r.max_ns)),
            sci(paced.and_then(|r| r.deadline_miss_ratio_strict.or(r.deadline_miss_ratio))),
            // A failed ring's CPU covers whatever its stages did while stuck: not a cost.
            pct(paced.filter(|r| !failed(r)).and_then(|r| r.cpu_pct)),
            stats3(unpaced),
            ratio_cell(paced, unpaced)
        );
        for (label, r) in [("1 kHz", paced), ("unpaced", unpaced)] {
            if let Some(r) = r.filter(|r| failed(r) || !r.warnings.is_empty()) {
                notes.push(format!(
                    "- {v} {label}{}: {}",
                    if failed(r) { " **failed**" } else { "" },
                    note(r)
                ));
            }
        }
    }
    if let Some(l) = loop_entry(rep) {
        let _ = writeln!(
            s,
            "| loop {}{} | the real stack (`arm-launch --wait {}`), n = 2 | {} | {} | {} | {} | n/a | n/a | n/a | n/a | n/a | {} |",
            l.strategy,
            if l.default { " **default**" } else { "" },
            l.strategy,
            stats3(Some(l)),
            us(l.max_ns),
            sci(l.deadline_miss_ratio_strict.or(l.deadline_miss_ratio)),
            pct(l.cpu_pct),
            ratio_s(l.ratio_to.get(VS_FUTEX).and_then(|x| x.p50)),
        );
    }
    if !notes.is_empty() {
        let _ = writeln!(s, "\n{}", notes.join("\n"));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(name: &str, strategy: &str, rate: Option<f64>, p50_us: u64) -> Run {
        let mut r = Run::new(name, strategy, "same-core", "realtime");
        r.rate_hz = rate;
        r.n_links = (name == names::LOOP).then_some(2);
        r.set_stats(&bench::stats::LatencySummary {
            p50_ns: p50_us * 1000,
            p90_ns: p50_us * 1100,
            p99_ns: p50_us * 1500,
            p999_ns: p50_us * 2000,
            p9999_ns: p50_us * 3000,
            max_ns: p50_us * 4000,
            count: 1000,
            saturated: 0,
        });
        r.cpu_pct = Some(5.0);
        r
    }

    #[test]
    fn rows_per_variant_ratios_to_futex_and_the_loop_row() {
        let mut rep = Report::default();
        rep.launcher_default
            .insert("strategy".into(), "futex".into());
        let mut l = entry(names::LOOP, "futex", Some(1000.0), 40);
        l.default = true;
        let mut up = entry(names::OLD_WAKE_FLOOR, "futex", None, 10);
        up.extra
            .insert("syscalls_per_hop".into(), serde_json::json!(2.0));
        up.extra.insert(
            "syscalls_top".into(),
            serde_json::json!([{"syscall": "futex", "per_hop": 2.0}]),
        );
        let mut bad = Run::new(
            names::OLD_WAKE_FLOOR,
            "ix2-sem-timed",
            "same-core",
            "realtime",
        );
        bad.rate_hz = Some(1000.0);
        bad.extra.insert("failed".into(), serde_json::json!(true));
        bad.warnings.push("a: the hello did not come around".into());
        rep.runs = vec![
            l,
            entry(names::OLD_WAKE_FLOOR, "futex", Some(1000.0), 20),
            up,
            entry(names::OLD_WAKE_FLOOR, "eventfd", Some(1000.0), 30),
            entry(names::OLD_WAKE_FLOOR, "eventfd", None, 15),
            bad,
        ];
        ratios(&mut rep);
        let r = |i: usize| rep.runs[i].ratio_to.get(VS_FUTEX).and_then(|x| x.p50);
        assert_eq!(r(0), Some(2.0), "loop 40 µs / futex 20 µs");
        assert_eq!(r(3), Some(1.5));
        assert_eq!(r(4), Some(1.5), "unpaced against unpaced");
        assert_eq!(r(5), None, "nothing measured");
        let mut s = String::new();
        section(&rep, &mut s);
        assert!(s.contains("## Wake-path floor (same run, three processes on core 0)"));
        assert!(s.contains("| futex 2.00 | 1.00 / 1.00 |"), "{s}");
        assert!(s.contains("| 1.50 / 1.50 |"), "{s}");
        assert!(
            s.contains("| ix2-sem-timed |") && s.contains("**failed** | – | –"),
            "{s}"
        );
        assert!(
            s.contains("- ix2-sem-timed 1 kHz **failed**: a: the hello"),
            "{s}"
        );
        assert!(
            s.contains("| loop futex **default** |") && s.contains("| 2.00 |"),
            "{s}"
        );
        let mut empty = String::new();
        section(&Report::default(), &mut empty);
        assert!(empty.is_empty());
    }
}
