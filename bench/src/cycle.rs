//! Cost of one control cycle (state observer + NDO + LQR with compensation), in process, for
//! n = 2, 4, 7 and 16 links, timed per cycle with hdrhistogram. The plant is stepped too (so
//! the estimator sees realistic inputs) but is not timed. The measurement itself is
//! [`bench::compute::measure`], which `arm-bench run` also reports as `in_process`.
//!
//! `cargo run --release -p arm-bench --bin arm-bench-cycle [-- CYCLES]`

use bench::compute::measure;

fn main() -> anyhow::Result<()> {
    let cycles: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200_000);
    println!(
        "| n links | cycles | p50 [ns] | p99 [ns] | p99.9 [ns] | max [ns] | mean [ns] | invalid |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for n in [2usize, 4, 7, 16] {
        let r = measure(n, cycles)?;
        let s = r.stats;
        println!(
            "| {n} | {} | {} | {} | {} | {} | {:.0} | {} |",
            s.count, s.p50_ns, s.p99_ns, s.p999_ns, s.max_ns, r.mean_ns, r.invalid
        );
    }
    Ok(())
}
