//! What a benchmark process costs: CPU time (getrusage) and heap allocations (the
//! `stats_alloc` counting allocator that the `arm-bench` binary installs) between
//! [`Meter::start`] and [`Meter::finish`].

use std::time::Instant;

use nix::sys::resource::{getrusage, UsageWho};
use serde::{Deserialize, Serialize};
use stats_alloc::INSTRUMENTED_SYSTEM;

/// CPU and allocation cost of a measured loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Cost {
    /// User + system CPU time over the loop \[s\] (all threads of the process).
    pub cpu_s: f64,
    /// Wall time of the loop \[s\].
    pub wall_s: f64,
    /// `cpu_s / wall_s` in % of one core.
    pub cpu_pct: f64,
    /// Heap allocations during the loop.
    pub allocs_in_loop: u64,
    /// `allocs_in_loop / cycles`.
    pub allocs_per_cycle: f64,
    /// Whether allocations were counted at all (the counting allocator is installed).
    pub alloc_counting: bool,
}

/// CPU seconds (user + system) of `who`.
pub fn cpu_seconds(who: UsageWho) -> f64 {
    getrusage(who).map_or(0.0, |u| {
        let tv = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
        tv(u.user_time()) + tv(u.system_time())
    })
}

fn allocations() -> u64 {
    INSTRUMENTED_SYSTEM.stats().allocations as u64
}

/// A running measurement.
#[derive(Debug, Clone, Copy)]
pub struct Meter {
    t0: Instant,
    cpu0: f64,
    allocs0: u64,
    counting: bool,
}

impl Meter {
    /// Starts measuring now; probes once whether allocations are counted.
    pub fn start() -> Self {
        let before = allocations();
        drop(std::hint::black_box(Box::new(0u64)));
        let counting = allocations() > before;
        Self {
            t0: Instant::now(),
            cpu0: cpu_seconds(UsageWho::RUSAGE_SELF),
            allocs0: allocations(),
            counting,
        }
    }

    /// The cost since [`start`](Self::start) of a loop that ran `cycles` cycles.
    pub fn finish(&self, cycles: u64) -> Cost {
        let allocs = allocations().saturating_sub(self.allocs0);
        let wall_s = self.t0.elapsed().as_secs_f64();
        let cpu_s = (cpu_seconds(UsageWho::RUSAGE_SELF) - self.cpu0).max(0.0);
        Cost {
            cpu_s,
            wall_s,
            cpu_pct: if wall_s > 0.0 {
                100.0 * cpu_s / wall_s
            } else {
                0.0
            },
            allocs_in_loop: allocs,
            allocs_per_cycle: if cycles > 0 {
                allocs as f64 / cycles as f64
            } else {
                0.0
            },
            alloc_counting: self.counting,
        }
    }
}
