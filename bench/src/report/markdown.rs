//! The report as one Markdown table: a row per entry of the product bench, in the order they
//! ran, with the figures the README's performance table takes (p50, p99, p99.99 and max
//! latency, deadline misses, CPU), the host jitter of the same run among them.

use std::fmt::Write as _;

use super::{pct, rate_s, sci, us};
use crate::run::{names, Report, Run};

/// The entries the table shows (others, such as an older report's experiment entries, stay
/// in the JSON only).
const SHOWN: [&str; 13] = [
    names::LOOP,
    names::LOCKSTEP,
    names::LOOP_PAIRED,
    names::LOOP_ALONE,
    names::LOOP_WATCHED,
    names::ICEORYX2_RING,
    names::ICEORYX2_PINGPONG,
    names::UDS_RING,
    names::UDS_PAIRED,
    names::FUTEX_FLOOR,
    names::HOST_JITTER,
    names::IN_PROCESS,
    names::IN_PROCESS_SIM,
];

/// The Markdown of `rep`: one line saying where and how, then the table.
pub fn markdown(rep: &Report) -> String {
    let m = &rep.machine;
    let mut s = format!(
        "# arm-bench results\n\n{} × {}, kernel {}, {} build{}; launcher default `--wait {} --placement {}`. Latencies in µs (loop: sample k published → command k received by the driver); CPU in % of one core, all processes of the row; misses: deadline misses (host jitter: gaps of at least one period).\n\n",
        m.cores,
        m.cpu_model,
        m.kernel,
        m.build_profile,
        m.git_commit
            .as_deref()
            .map_or(String::new(), |c| format!(" of {}", &c[..c.len().min(12)])),
        rep.launcher_default.get("strategy").map_or("?", String::as_str),
        rep.launcher_default.get("placement").map_or("?", String::as_str),
    );
    s.push_str("| entry | strategy | placement | rate | n | mode | cycles | p50 | p99 | p99.99 | max | misses | miss ratio | CPU % | cycles/s |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rep.runs.iter().filter(|r| SHOWN.contains(&r.name.as_str())) {
        row(&mut s, r);
    }
    s
}

/// One entry's row.
fn row(s: &mut String, r: &Run) {
    let mut entry = r.name.clone();
    if r.default {
        entry.push_str(" **default**");
    }
    if let Some(p) = r.pair {
        let _ = write!(entry, " #{p}");
    }
    if r.timed_out {
        entry.push_str(" (timed out)");
    }
    let _ = writeln!(
        s,
        "| {entry} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
        r.strategy,
        r.placement,
        rate_s(r.rate_hz),
        r.n_links.map_or("–".into(), |n| n.to_string()),
        r.mode,
        r.cycles,
        us(r.p50_ns),
        us(r.p99_ns),
        us(r.p9999_ns),
        us(r.max_ns),
        r.deadline_misses.map_or("–".into(), |m| m.to_string()),
        sci(r.deadline_miss_ratio),
        pct(r.cpu_pct),
        r.cycles_per_s.map_or("–".into(), |c| format!("{c:.0}")),
    );
}
