//! `arm-bench`: what the arm control stack costs, measured on this machine.
//!
//! `scripts/bench.sh` builds release and runs `arm-bench run`, which measures the real stack
//! (driver, estimator and controller as three processes over iceoryx2, through `arm-launch`)
//! and, in the same run, the baselines it is judged against: a bare iceoryx2 ring of three
//! processes forwarding the same payloads, a bare iceoryx2 ping-pong, the same ring over Unix
//! domain sockets, the in-process control cycle and a host-jitter meter. It sweeps the wait
//! strategies and core placements, the loop rates and the number of links, measures lockstep
//! throughput against the in-process simulator, and writes `bench/results/latest.json` plus
//! one Markdown table of it. `arm-bench ab` runs the default loop from two folders of
//! binaries in alternating pairs, for before/after comparisons in one run.
//!
//! The baselines are subcommands of the same binary (`ring-stage`, `uds-stage`,
//! `floor-stage`, `jitter`, `in-process`, `sim`, `alloc-probe`), each spawned as its own
//! process by the harness; the rings share one head loop and one forwarding loop
//! ([`relay`]) and differ only in their transport. The futex floor ([`floor`]) is the ring
//! with the cheapest blocking wake, the floor the loop's wake path is compared with; the
//! other wake variants are the experiment in `experiments/wake-floor`, which reuses this
//! library. The loop's binaries, processes and files the bench relies on are in
//! [`topology`].
//!
//! The in-process measurement is a library function:
//!
//! ```no_run
//! # fn main() -> anyhow::Result<()> {
//! let r = bench::compute::measure(2, 20_000)?;
//! println!("n = 2: p50 {} ns, p99 {} ns", r.stats.p50_ns, r.stats.p99_ns);
//! # Ok(())
//! # }
//! ```

pub mod compute;
pub mod floor;
pub mod harness;
pub mod jitter;
pub mod meter;
pub mod pace;
pub mod probe;
pub mod relay;
pub mod report;
pub mod ring;
pub mod role;
pub mod run;
pub mod stats;
pub mod topology;
pub mod uds;
pub mod witness;
