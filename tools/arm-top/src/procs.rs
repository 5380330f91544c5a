//! CPU of the domain's processes: the nodes iceoryx2 lists for the domain give names and
//! pids, each process's CPU-time clock their CPU time; the share is the difference between
//! two reads.

use std::collections::HashMap;

/// One process's CPU over the last window.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProcCpu {
    /// iceoryx2 node name (`arm-estimator`, `arm-driver-sim`, ...).
    pub name: String,
    /// Process id.
    pub pid: i32,
    /// Share of one core over the window [%] (`None` on the first read).
    pub cpu_pct: Option<f64>,
}

/// User + system CPU time [clock ticks] from a `/proc/<pid>/stat` line.
pub fn stat_ticks(stat: &str) -> Option<u64> {
    // The command name (field 2) may hold spaces and parentheses: fields count from the last ')'.
    let rest = stat.rsplit_once(')')?.1;
    let mut f = rest.split_whitespace();
    // After ')': state is field 3, utime 14, stime 15.
    let utime: u64 = f.nth(11)?.parse().ok()?;
    let stime: u64 = f.next()?.parse().ok()?;
    Some(utime + stime)
}

/// CPU time of process `pid` [ns] from its CPU-time clock. `/proc/<pid>/stat` counts clock
/// ticks (10 ms): a stage using under 1 % of a core read 0 ticks in some 1 s windows.
fn clock_ns(pid: i32) -> Option<u64> {
    let clock = nix::time::clock_getcpuclockid(nix::unistd::Pid::from_raw(pid)).ok()?;
    let t = nix::time::clock_gettime(clock).ok()?;
    Some(u64::try_from(t.tv_sec()).ok()? * 1_000_000_000 + u64::try_from(t.tv_nsec()).ok()?)
}

/// Reads the CPU of the processes named each window.
#[derive(Debug)]
pub struct CpuReader {
    ticks_per_s: f64,
    last: HashMap<i32, u64>,
}

impl Default for CpuReader {
    fn default() -> Self {
        Self::new()
    }
}

impl CpuReader {
    /// A reader with the kernel's clock-tick rate.
    pub fn new() -> Self {
        let hz = nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK)
            .ok()
            .flatten()
            .unwrap_or(100);
        Self {
            ticks_per_s: hz as f64,
            last: HashMap::new(),
        }
    }

    /// The CPU of `peers` (name, pid) over the last `window_s` seconds.
    pub fn read(&mut self, peers: &[(String, i32)], window_s: f64) -> Vec<ProcCpu> {
        let mut now = HashMap::new();
        let out = peers
            .iter()
            .map(|(name, pid)| {
                // The clock ticks only where the clock cannot be read.
                let ns = clock_ns(*pid).or_else(|| {
                    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
                    Some((stat_ticks(&s)? as f64 * 1e9 / self.ticks_per_s) as u64)
                });
                let cpu_pct = match (ns, self.last.get(pid)) {
                    (Some(t), Some(&t0)) if window_s > 0.0 => {
                        Some(100.0 * t.saturating_sub(t0) as f64 * 1e-9 / window_s)
                    }
                    _ => None,
                };
                if let Some(t) = ns {
                    now.insert(*pid, t);
                }
                ProcCpu {
                    name: name.clone(),
                    pid: *pid,
                    cpu_pct,
                }
            })
            .collect();
        self.last = now;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_utime_plus_stime_even_with_a_strange_command_name() {
        let line = "4242 (arm (x) y) S 1 4242 4242 0 -1 4194560 2279 0 0 0 123 45 0 0 20 0 \
                    3 0 1000 100000 500 18446744073709551615 1 1 0 0 0 0 0 0 0 0 0 0 17 0";
        assert_eq!(stat_ticks(line), Some(168));
        assert_eq!(stat_ticks("garbage"), None);
    }

    #[test]
    fn this_process_is_read_and_its_share_comes_from_the_second_read_on() {
        let mut r = CpuReader::new();
        let me = vec![("me".to_owned(), std::process::id() as i32)];
        assert_eq!(r.read(&me, 1.0)[0].cpu_pct, None);
        // Burn CPU until the kernel has counted some (its clock ticks are 10 ms), then read.
        let own = || stat_ticks(&std::fs::read_to_string("/proc/self/stat").unwrap());
        let (t, start) = (std::time::Instant::now(), own());
        let mut x = 0u64;
        let min = std::time::Duration::from_millis(200);
        while (own() == start || t.elapsed() < min)
            && t.elapsed() < std::time::Duration::from_secs(10)
        {
            for _ in 0..100_000 {
                x = std::hint::black_box(x.wrapping_add(1));
            }
        }
        let pct = r.read(&me, t.elapsed().as_secs_f64())[0].cpu_pct.unwrap();
        // At most the two threads of this test binary, plus a tick's rounding.
        assert!(pct > 0.0 && pct < 210.0, "{pct}");
    }

    #[test]
    fn less_cpu_than_a_clock_tick_is_read_as_more_than_none() {
        let mut r = CpuReader::new();
        let me = vec![("me".to_owned(), std::process::id() as i32)];
        r.read(&me, 1.0);
        // 3 ms of CPU, under the 10 ms a clock tick of /proc/<pid>/stat counts.
        let t = std::time::Instant::now();
        let mut x = 0u64;
        while t.elapsed() < std::time::Duration::from_millis(3) {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        let pct = r.read(&me, 1.0)[0].cpu_pct.unwrap();
        // 3 ms in a window taken as 1 s, if the host ran this thread for most of them.
        assert!((0.1..210.0).contains(&pct), "{pct}");
    }
}
