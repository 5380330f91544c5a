//! The hypervisor's accounting of CPU time it did not give this VM (`steal` in /proc/stat),
//! so that a delay the host caused can be told apart from one the software caused.

/// CPU time counters of all CPUs together, from the `cpu` line of /proc/stat, in clock ticks
/// (`USER_HZ`, 100 per second on every Linux ABI).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuTimes {
    /// user + nice + system + idle + iowait + irq + softirq + steal.
    pub total: u64,
    /// Time the hypervisor ran something else while this VM's vCPUs wanted to run.
    pub steal: u64,
}

/// Milliseconds per clock tick of /proc/stat (`USER_HZ` = 100).
pub const MS_PER_TICK: f64 = 10.0;

impl CpuTimes {
    /// The counters now; `None` where /proc/stat is missing or unreadable (not Linux).
    pub fn now() -> Option<Self> {
        Self::parse(&std::fs::read_to_string("/proc/stat").ok()?)
    }

    /// Parses the text of /proc/stat.
    pub fn parse(text: &str) -> Option<Self> {
        let line = text.lines().find(|l| l.starts_with("cpu "))?;
        let v: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .take(8)
            .filter_map(|x| x.parse().ok())
            .collect();
        (v.len() == 8).then(|| Self {
            total: v.iter().sum(),
            steal: v[7],
        })
    }

    /// Steal from `self` to `later` in % of all CPU time between them.
    pub fn steal_pct(self, later: Self) -> Option<f64> {
        let dt = later.total.checked_sub(self.total)?;
        (dt > 0).then(|| 100.0 * later.steal.saturating_sub(self.steal) as f64 / dt as f64)
    }

    /// Steal from `self` to `later` [ms], summed over the CPUs (±10 ms: one clock tick).
    pub fn steal_ms(self, later: Self) -> f64 {
        later.steal.saturating_sub(self.steal) as f64 * MS_PER_TICK
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_cpu_line_and_computes_steal() {
        let a = CpuTimes::parse("cpu  100 0 20 800 5 0 5 70 0 0\ncpu0 50 0 10 400 2 0 2 35 0 0\n")
            .unwrap();
        assert_eq!(
            a,
            CpuTimes {
                total: 1000,
                steal: 70
            }
        );
        let b = CpuTimes {
            total: 1200,
            steal: 80,
        };
        assert_eq!(a.steal_pct(b), Some(5.0));
        assert_eq!(a.steal_ms(b), 100.0);
        assert_eq!(b.steal_pct(a), None, "counters never go back");
        assert_eq!(CpuTimes::parse("cpu  1 2 3\n"), None);
        assert_eq!(CpuTimes::parse("intr 5\n"), None);
    }
}
