//! The command-line arguments every arm service binary shares, to be `#[command(flatten)]`ed
//! into each binary's own `Args`.

use std::path::PathBuf;
use std::time::Duration;

/// Arguments common to all arm service binaries.
///
/// ```
/// use clap::Parser;
/// #[derive(Parser)]
/// struct Args {
///     #[command(flatten)]
///     common: arm_ipc::CommonArgs,
/// }
/// let a = Args::parse_from(["arm-x", "--domain", "test-1", "--wait", "spin-block"]);
/// assert_eq!(a.common.domain, "test-1");
/// assert_eq!(a.common.wait, arm_ipc::WaitStrategy::SpinBlock);
/// ```
#[derive(Debug, Clone, PartialEq, Eq, clap::Args)]
pub struct CommonArgs {
    /// System configuration (TOML). If omitted, the binary uses its built-in default scenario.
    #[arg(long, value_name = "PATH")]
    pub config: Option<PathBuf>,

    /// Isolation domain: the iceoryx2 resource prefix. Processes only see peers of the same
    /// domain, so concurrent runs and tests must use different ones. ASCII letters, digits,
    /// '-' and '_', at most 64 characters.
    #[arg(long, value_name = "NAME", default_value = "arm", value_parser = parse_domain)]
    pub domain: String,

    /// Pin this process to CPU core N (core_affinity). Unpinned if omitted.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,

    /// Run the loop thread under SCHED_FIFO at this priority (1-99; 0 = ordinary
    /// scheduling). Refused without CAP_SYS_NICE, which is logged, not fatal.
    #[arg(long, value_name = "N", default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=99))]
    pub rt_priority: u8,

    /// How to wait for the next input sample.
    #[arg(long, value_enum, default_value_t = WaitStrategy::Futex)]
    pub wait: WaitStrategy,

    /// For `--wait spin-block`: microseconds to spin on receive before blocking on the
    /// doorbell.
    #[arg(long, value_name = "N", default_value_t = 20)]
    pub spin_us: u64,

    /// Directory for this process's per-cycle CSV log. No CSV log if omitted.
    #[arg(long, value_name = "PATH")]
    pub log_dir: Option<PathBuf>,

    /// `realtime`: the driver paces itself by the clock. `lockstep`: the driver waits for the
    /// command answering each sample before the next tick (deterministic, as fast as possible).
    #[arg(long, value_enum, default_value_t = RunMode::Realtime)]
    pub mode: RunMode,
    /// Test hook: these send attempts of the process's publisher (0-based, comma-separated)
    /// fail as if iceoryx2 could not loan a sample (`SampleTx::fail_sends_for_test`).
    #[arg(long, hide = true, value_delimiter = ',', value_name = "N,M")]
    pub fail_sends_for_test: Vec<u64>,
    /// Test hook: the loop allocates once per cycle, so that tests can check that the
    /// summary's `own_allocs_per_cycle` sees an allocation of the stack's own.
    #[arg(long, hide = true)]
    pub alloc_per_cycle_for_test: bool,
}

impl CommonArgs {
    /// The wait strategy and its spin window, as the endpoints take it.
    pub fn wait_config(&self) -> WaitConfig {
        WaitConfig {
            strategy: self.wait,
            spin: Duration::from_micros(self.spin_us),
        }
    }
}

/// How a receiver waits for the next sample. See `docs/wake-path.md` for measured costs: on 2
/// vCPUs, three spinning processes starve each other, and the futex doorbell is the fastest
/// blocking wake, so `futex` is the default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Spin on `receive()`. Lowest latency for two parties on two cores; burns a core.
    Busy,
    /// `receive()`, then `std::thread::yield_now()`. Best median when stages share a core.
    Yield,
    /// Block on the service's doorbell, a futex in shared memory the publisher rings after
    /// each send. ~0% CPU when idle; the fastest blocking wake.
    #[default]
    Futex,
    /// Block on the iceoryx2 event the publisher notifies after each send (a Unix datagram
    /// socket). ~0% CPU when idle; about 3× the futex's wake-up cost per hop.
    Event,
    /// Spin for `--spin-us`, then block on the doorbell.
    SpinBlock,
}

/// How the driver advances time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunMode {
    /// Paced by the clock at the configured rate.
    #[default]
    Realtime,
    /// Each tick waits for the command answering the previous sample.
    Lockstep,
}

impl RunMode {
    /// The launcher's wait strategy for this mode: `futex` in realtime (the benchmark's best
    /// latency per CPU on two cores), `yield` in lockstep (nothing to save by sleeping; its
    /// profile spent over half of the core in event wake-ups).
    pub fn default_wait(self) -> WaitStrategy {
        match self {
            RunMode::Realtime => WaitStrategy::Futex,
            RunMode::Lockstep => WaitStrategy::Yield,
        }
    }
}

/// A wait strategy plus its parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WaitConfig {
    /// The strategy.
    pub strategy: WaitStrategy,
    /// Spin window for [`WaitStrategy::SpinBlock`].
    pub spin: Duration,
}

impl WaitConfig {
    /// `strategy` with the default 20 µs spin window.
    pub const fn new(strategy: WaitStrategy) -> Self {
        Self {
            strategy,
            spin: Duration::from_micros(20),
        }
    }
}

impl Default for WaitConfig {
    fn default() -> Self {
        Self::new(WaitStrategy::Futex)
    }
}

/// Longest accepted domain name. The prefix ends up in file names under `/dev/shm` and
/// `/tmp/iceoryx2`, together with a hash and a suffix, which must fit iceoryx2's file names.
pub const MAX_DOMAIN_LEN: usize = 64;

/// Validates a `--domain` value: non-empty, at most [`MAX_DOMAIN_LEN`] of `[A-Za-z0-9_-]`.
pub fn parse_domain(s: &str) -> Result<String, String> {
    if s.is_empty() || s.len() > MAX_DOMAIN_LEN {
        return Err(format!(
            "domain must be 1..={MAX_DOMAIN_LEN} characters long"
        ));
    }
    if let Some(c) = s
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '-' || *c == '_'))
    {
        return Err(format!(
            "domain may contain only ASCII letters, digits, '-' and '_' (found {c:?})"
        ));
    }
    Ok(s.to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Args {
        #[command(flatten)]
        common: CommonArgs,
    }

    #[test]
    fn defaults_are_futex_wait_realtime_and_domain_arm() {
        let a = Args::parse_from(["x"]).common;
        assert_eq!(a.domain, "arm");
        assert_eq!(a.wait, WaitStrategy::Futex);
        assert_eq!(a.spin_us, 20);
        assert_eq!(a.mode, RunMode::Realtime);
        assert_eq!(a.cpu, None);
        assert_eq!(a.config, None);
        assert_eq!(a.log_dir, None);
    }

    #[test]
    fn all_options_parse() {
        let a = Args::parse_from([
            "x",
            "--config",
            "c.toml",
            "--domain",
            "t_1-a",
            "--cpu",
            "1",
            "--wait",
            "yield",
            "--spin-us",
            "5",
            "--log-dir",
            "out",
            "--mode",
            "lockstep",
        ])
        .common;
        assert_eq!(a.config, Some(PathBuf::from("c.toml")));
        assert_eq!(a.cpu, Some(1));
        assert_eq!(a.wait, WaitStrategy::Yield);
        assert_eq!(a.wait_config().spin, Duration::from_micros(5));
        assert_eq!(a.log_dir, Some(PathBuf::from("out")));
        assert_eq!(a.mode, RunMode::Lockstep);
    }

    #[test]
    fn domain_with_path_separator_is_rejected() {
        assert!(Args::try_parse_from(["x", "--domain", "a/b"]).is_err());
        assert!(Args::try_parse_from(["x", "--domain", ""]).is_err());
        assert!(parse_domain(&"a".repeat(MAX_DOMAIN_LEN + 1)).is_err());
    }
}

/// Parses the test hooks' `KIND@CYCLE` entries (`--inject-*-for-test`): each KIND is one of
/// `kinds` (its name and what it stands for), each CYCLE a sample's sequence number.
pub fn parse_kind_at_cycle<T: Copy>(
    items: &[String],
    kinds: &[(&str, T)],
) -> Result<Vec<(u64, T)>, String> {
    let names = || kinds.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ");
    items
        .iter()
        .map(|it| {
            let (kind, cycle) = it
                .split_once('@')
                .ok_or_else(|| format!("{it:?}: expected KIND@CYCLE"))?;
            let value = kinds
                .iter()
                .find(|(n, _)| *n == kind)
                .map(|(_, v)| *v)
                .ok_or_else(|| format!("{it:?}: KIND must be one of {}", names()))?;
            let cycle = cycle.parse().map_err(|_| format!("{it:?}: bad cycle"))?;
            Ok((cycle, value))
        })
        .collect()
}

#[cfg(test)]
mod kind_at_cycle_tests {
    #![allow(clippy::unwrap_used)]
    use super::parse_kind_at_cycle;

    #[test]
    fn entries_parse_in_order_and_bad_ones_are_named() {
        let kinds = [("nan", 1), ("big", 2)];
        let items = ["nan@3".to_owned(), "big@1".to_owned()];
        assert_eq!(
            parse_kind_at_cycle(&items, &kinds),
            Ok(vec![(3, 1), (1, 2)])
        );
        let e = parse_kind_at_cycle(&["zero@1".into()], &kinds).unwrap_err();
        assert!(e.contains("one of nan, big"), "{e}");
        assert!(parse_kind_at_cycle(&["nan".into()], &kinds).is_err());
        assert!(parse_kind_at_cycle(&["nan@x".into()], &kinds).is_err());
    }
}
