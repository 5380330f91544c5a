//! What a service loop costs the machine: CPU time and heap allocations between
//! [`LoopMeter::start`] (after set-up) and [`LoopMeter::finish`] (after the last cycle).
//!
//! Allocations are counted by `stats_alloc`'s instrumented system allocator, which each
//! service binary installs with [`counting_allocator!`]; a binary that did not install it
//! reports `alloc_counting: false` instead of a misleading zero. The installed allocator also
//! counts, apart, the allocations made on the thread that started the [`LoopMeter`] (the loop
//! thread): helper threads (the CSV writer, the driver's peer watch listing nodes in the safe
//! state) allocate too, and a process-wide count blamed those on the cycle.

use std::time::Instant;

use nix::sys::resource::{getrusage, UsageWho};

/// Installs the counting global allocator ([`arm_loop_alloc::LoopCounting`]: one relaxed
/// atomic add per allocation, two on the loop thread). Put it at the top level of a service
/// binary's `main.rs`.
#[macro_export]
macro_rules! counting_allocator {
    () => {
        #[global_allocator]
        static GLOBAL: $crate::meter::LoopCounting = $crate::meter::LoopCounting::new();
    };
}

pub use arm_loop_alloc::{LoopCounting, StatsAlloc, INSTRUMENTED_SYSTEM};

pub use arm_schema::LoopCost;

/// Started after set-up, finished after the loop.
#[derive(Debug)]
pub struct LoopMeter {
    t0: Instant,
    cpu0: f64,
    allocs0: u64,
    loop_allocs0: u64,
    counting: bool,
}

fn cpu_seconds() -> f64 {
    getrusage(UsageWho::RUSAGE_SELF).map_or(0.0, |u| {
        let tv = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
        tv(u.user_time()) + tv(u.system_time())
    })
}

fn allocations() -> u64 {
    arm_loop_alloc::process_allocations()
}

impl LoopMeter {
    /// Starts measuring, and marks the calling thread as the loop thread. Probes once
    /// whether the counting allocator is installed.
    pub fn start() -> Self {
        arm_loop_alloc::mark_loop_thread();
        let before = allocations();
        let probe = std::hint::black_box(Box::new(0u64));
        drop(probe);
        let counting = allocations() > before;
        Self {
            t0: Instant::now(),
            cpu0: cpu_seconds(),
            allocs0: allocations(),
            loop_allocs0: arm_loop_alloc::loop_thread_allocations(),
            counting,
        }
    }

    /// Heap allocations since [`start`](Self::start) (0 without the counting allocator).
    pub fn allocs_so_far(&self) -> u64 {
        allocations().saturating_sub(self.allocs0)
    }

    /// The cost of the loop that ran `cycles` cycles and loaned `loans` samples from
    /// iceoryx2, at `allocs_per_loan` allocations each as measured on the loop thread before
    /// the loop ([`crate::SampleTx::measure_loan_allocations`]): those are subtracted from
    /// the loop thread's count, and the rest, per cycle, is `own_allocs_per_cycle` (negative
    /// if the loop allocated less per loan than measured). Unmeasured (`None`), nothing is
    /// subtracted.
    pub fn finish_measured(
        &self,
        cycles: u64,
        loans: u64,
        allocs_per_loan: Option<f64>,
    ) -> LoopCost {
        let mut cost = self.finish(cycles, 0);
        let in_loans = allocs_per_loan.map_or(0, |a| (a * loans as f64).round() as u64);
        cost.allocs_in_iceoryx2_loan = in_loans;
        if cycles > 0 {
            let own = cost.loop_thread_allocs as f64 - in_loans as f64;
            cost.own_allocs_per_cycle = own / cycles as f64;
        }
        cost
    }

    /// The cost of the loop that ran `cycles` cycles and sent `samples_sent` samples,
    /// assuming one iceoryx2 allocation per sample sent (see [`Self::finish_measured`] for
    /// the measured figure).
    pub fn finish(&self, cycles: u64, samples_sent: u64) -> LoopCost {
        let wall_s = self.t0.elapsed().as_secs_f64();
        let cpu_s = (cpu_seconds() - self.cpu0).max(0.0);
        let allocs = self.allocs_so_far();
        let loop_allocs =
            arm_loop_alloc::loop_thread_allocations().saturating_sub(self.loop_allocs0);
        let per_cycle = |a: u64| {
            if cycles > 0 {
                a as f64 / cycles as f64
            } else {
                0.0
            }
        };
        LoopCost {
            cpu_pct: if wall_s > 0.0 {
                100.0 * cpu_s / wall_s
            } else {
                0.0
            },
            cpu_s,
            wall_s,
            allocs_in_loop: allocs,
            loop_thread_allocs: loop_allocs,
            allocs_per_cycle: per_cycle(allocs),
            allocs_in_iceoryx2_loan: if self.counting { samples_sent } else { 0 },
            own_allocs_per_cycle: per_cycle(loop_allocs.saturating_sub(samples_sent)),
            alloc_counting: self.counting,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_the_counting_allocator_says_so() {
        // The test binary does not install it.
        let m = LoopMeter::start();
        let v: Vec<u64> = (0..1000).collect();
        std::hint::black_box(&v);
        let cost = m.finish(10, 0);
        assert!(!cost.alloc_counting);
        assert_eq!(cost.allocs_in_loop, 0);
    }

    #[test]
    fn cpu_time_of_a_busy_loop_is_counted() {
        let m = LoopMeter::start();
        let t = Instant::now();
        // Spin until the process has used 20 ms of CPU (not of wall time, of which a host
        // may take any share), on the clock the meter reads.
        let cpu0 = cpu_seconds();
        let mut x = 0u64;
        while cpu_seconds() - cpu0 < 0.02 {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        let wall = t.elapsed().as_secs_f64();
        let cost = m.finish(1, 0);
        assert!(cost.wall_s >= wall, "{cost:?}");
        assert!(cost.cpu_s >= 0.02, "{cost:?}");
    }
}
