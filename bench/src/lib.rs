//! `arm-bench`: what the arm control stack costs, measured on this machine.
//!
//! `scripts/bench.sh` builds release and runs `arm-bench run`, which measures the real stack
//! (driver, estimator and controller as three processes over iceoryx2, through `arm-launch`)
//! and, in the same run, the baselines it is judged against: a bare iceoryx2 ring of three
//! processes forwarding the same payloads, a bare iceoryx2 ping-pong, the same ring over Unix
//! domain sockets, the in-process control cycle and a host-jitter meter. It sweeps the wait
//! strategies and core placements, the loop rates and the number of links, measures lockstep
//! throughput against the in-process simulator, and writes `bench/results/latest.json` plus
//! a Markdown rendering with the goals of the benchmark issue.
//!
//! The baselines are subcommands of the same binary (`ring-stage`, `uds-stage`,
//! `floor-stage`, `jitter`, `in-process`, `sim`, `alloc-probe`), each spawned as its own
//! process by the harness; the rings share one head loop and one forwarding loop
//! ([`relay`]) and differ only in their transport. The wake-path floor ([`floor`])
//! compares, in the same run, what waking the next process costs with a futex, an eventfd,
//! a Unix socket and iceoryx2's events, three processes on one core, with syscalls per hop
//! counted under `strace`.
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
pub mod strace;
pub mod uds;
