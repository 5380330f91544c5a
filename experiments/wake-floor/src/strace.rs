//! Syscall counts from `strace -c` summaries, and syscalls per hop from two runs of
//! different lengths (start-up and shut-down cancel out).

use std::collections::BTreeMap;
use std::path::Path;

/// Where `strace` is expected.
pub const STRACE: &str = "/usr/bin/strace";

/// Calls per syscall name of one or more `strace -c` summaries added up (`total` excluded).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counts(pub BTreeMap<String, u64>);

impl Counts {
    /// Parses one `strace -c` (or `-f -c`) summary table. The columns are found from the
    /// dashed rule under the header, so blank cells (no errors, no usecs/call in old
    /// versions' total row) do not shift them.
    pub fn parse(text: &str) -> Option<Self> {
        let lines: Vec<&str> = text.lines().collect();
        let header = lines
            .iter()
            .position(|l| l.contains("calls") && l.contains("syscall"))?;
        let rule = lines.get(header + 1)?;
        let cols: Vec<(usize, usize)> = {
            let mut v = Vec::new();
            let b = rule.as_bytes();
            let mut i = 0;
            while i < b.len() {
                if b[i] == b'-' {
                    let s = i;
                    while i < b.len() && b[i] == b'-' {
                        i += 1;
                    }
                    v.push((s, i));
                } else {
                    i += 1;
                }
            }
            v
        };
        let names: Vec<&str> = lines[header].split_whitespace().collect();
        let calls_col = names.iter().position(|n| *n == "calls")?;
        let (calls_col, name_col) = (
            // "% time" is two words for one column.
            calls_col.checked_sub(usize::from(names.first() == Some(&"%")))?,
            cols.len().checked_sub(1)?,
        );
        let cell = |l: &str, c: usize| -> String {
            let (s, e) = cols[c];
            let e = if c == name_col { l.len() } else { e };
            l.get(s.min(l.len())..e.min(l.len()))
                .unwrap_or("")
                .trim()
                .to_owned()
        };
        let mut out = BTreeMap::new();
        for l in &lines[header + 2..] {
            if l.starts_with("---") || l.trim().is_empty() {
                continue;
            }
            let name = cell(l, name_col);
            if name.is_empty() || name == "total" {
                continue;
            }
            if let Ok(n) = cell(l, calls_col).parse::<u64>() {
                *out.entry(name).or_insert(0) += n;
            }
        }
        Some(Self(out))
    }

    /// Reads and parses a summary file.
    pub fn read(path: &Path) -> Option<Self> {
        Self::parse(&std::fs::read_to_string(path).ok()?)
    }

    /// Adds `other` into `self`.
    pub fn add(&mut self, other: &Counts) {
        for (k, v) in &other.0 {
            *self.0.entry(k.clone()).or_insert(0) += v;
        }
    }

    /// All calls.
    pub fn total(&self) -> u64 {
        self.0.values().sum()
    }
}

/// Syscalls per hop from a short and a long run of the same ring: (long − short) per name,
/// divided by `hops_per_cycle × (cycles_long − cycles_short)`. Names whose difference is not
/// positive are left out. `None` if the long run did not run more cycles.
pub fn per_hop(
    short: &Counts,
    long: &Counts,
    cycles_short: u64,
    cycles_long: u64,
    hops_per_cycle: u64,
) -> Option<(f64, BTreeMap<String, f64>)> {
    let d =
        cycles_long.checked_sub(cycles_short).filter(|d| *d > 0)? as f64 * hops_per_cycle as f64;
    let mut by = BTreeMap::new();
    for (k, &v) in &long.0 {
        let s = short.0.get(k).copied().unwrap_or(0);
        if v > s {
            by.insert(k.clone(), (v - s) as f64 / d);
        }
    }
    let total = (long.total() as f64 - short.total() as f64) / d;
    Some((total, by))
}

/// Per-hop counts below this are start-up noise, not part of the hop.
pub const NOISE_PER_HOP: f64 = 0.01;

/// The `n` largest entries of `by` of at least [`NOISE_PER_HOP`], largest first.
pub fn top(by: &BTreeMap<String, f64>, n: usize) -> Vec<(String, f64)> {
    let mut v: Vec<(String, f64)> = by
        .iter()
        .filter(|(_, v)| **v >= NOISE_PER_HOP)
        .map(|(k, v)| (k.clone(), *v))
        .collect();
    v.sort_by(|a, b| {
        b.1.partial_cmp(&a.1)
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.0.cmp(&b.0))
    });
    v.truncate(n);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    const NEW: &str = "% time     seconds  usecs/call     calls    errors syscall
------ ----------- ----------- --------- --------- ----------------
 60.00    0.000300           3       100           futex
 30.00    0.000150           1       120        20 read
 10.00    0.000050          50         1           execve
------ ----------- ----------- --------- --------- ----------------
100.00    0.000500           2       221        20 total
";

    const OLD_TOTAL: &str = "% time     seconds  usecs/call     calls    errors syscall
------ ----------- ----------- --------- --------- ----------------
 60.00    0.000300           3      1100           futex
 40.00    0.000150           1       320        20 read
  0.00    0.000000           0         1           execve
------ ----------- ----------- --------- --------- ----------------
100.00    0.000450                  1421        20 total
";

    #[test]
    fn summaries_parse_by_column_and_per_hop_cancels_start_up() {
        let a = Counts::parse(NEW).expect("parses");
        assert_eq!(a.0["futex"], 100);
        assert_eq!(a.0["read"], 120);
        assert_eq!(a.total(), 221);
        let b = Counts::parse(OLD_TOTAL).expect("parses");
        assert_eq!(b.0["futex"], 1100);
        assert!(!b.0.contains_key("total"));
        let (total, by) = per_hop(&a, &b, 100, 600, 2).expect("more cycles");
        // futex: 1000 more over 500 cycles × 2 hops; read 200 more; execve once in each.
        assert_eq!(by["futex"], 1.0);
        assert_eq!(by["read"], 0.2);
        assert!(!by.contains_key("execve"));
        assert!((total - 1.2).abs() < 1e-9, "{total}");
        assert_eq!(top(&by, 1), vec![("futex".to_owned(), 1.0)]);
        assert!(per_hop(&a, &b, 600, 600, 3).is_none());
        let mut s = a.clone();
        s.add(&a);
        assert_eq!(s.0["futex"], 200);
        assert!(Counts::parse("no table here").is_none());
    }
}
