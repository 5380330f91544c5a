//! The launcher's command line, and what follows from more than one option: the wait
//! strategy, the placement and the SCHED_FIFO priority the loops actually get. The defaults
//! are `arm_ipc::launch`'s, which the benchmarks read too.

use std::path::PathBuf;

use arm_ipc::launch::{default_placement, default_wait, Placement, DEFAULT_RT_PRIORITY};
use arm_ipc::{RunMode, WaitStrategy};
use arm_schema::{Topology, TopologyError};
use clap::{Parser, ValueEnum};

/// Which NDO settings to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum NdoSel {
    On,
    Off,
    Both,
}

impl NdoSel {
    /// The settings to run (NDO on?), in this order.
    pub fn settings(self) -> &'static [bool] {
        match self {
            NdoSel::On => &[true],
            NdoSel::Off => &[false],
            NdoSel::Both => &[true, false],
        }
    }
}

/// What the exit status of `arm-launch` means (shown by `--help`).
const EXIT_CODES: &str = "\
Exit status:
  0    every run completed without a safe stop
  1    a process failed or a run did not complete, or an error before or after the runs
  2    invalid command line, or the domain is in use by another launch
  3    a run ended in the safe state, or a process found an input invalid (all processes
       exited normally): its summary.json has completed: false and no control result
  130  interrupted (Ctrl-C / SIGTERM); the logs of what ran are kept";

/// Runs the paper's two-link scenario (or any scenario) through driver, estimator and
/// controller processes and writes results and plots.
///
/// Exits 0 only when every run completed without a safe stop; 3 when a run ended in the
/// safe state, 1 when a process failed, 130 on Ctrl-C (see `EXIT_CODES`, printed by --help).
#[derive(Debug, Clone, Parser)]
#[command(name = "arm-launch", version, after_help = EXIT_CODES)]
pub struct Args {
    /// Scenario file (default: config/paper_two_link.toml, built in).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// NDO compensation on, off or both (two runs).
    #[arg(long, value_enum, default_value_t = NdoSel::Both)]
    pub ndo: NdoSel,
    /// `realtime`: driver on the wall clock; `lockstep`: deterministic, as fast as possible.
    #[arg(long, value_enum, default_value_t = RunMode::Realtime)]
    pub mode: RunMode,
    /// Run the in-process simulator instead of three processes (the reference).
    #[arg(long)]
    pub in_process: bool,
    /// How estimator, controller and driver wait for samples. Default: `futex` in realtime
    /// (the fastest blocking wake, see docs/design/wake-path.md), `yield` in lockstep (no
    /// idle time to save; more cycles per second than a blocking wake, docs/benchmarks.md).
    #[arg(long, value_enum)]
    pub wait: Option<WaitStrategy>,
    /// SCHED_FIFO priority of the loop threads (0 = ordinary scheduling): the estimator runs
    /// at N, the controller at N+1, the driver at N+2. Keeps other work on the machine (a
    /// compiler, tests) from delaying the cycle; the steps make each hand-off preempt the
    /// sender, so a stage's logging runs after the driver holds its command, and a runaway
    /// estimator or controller cannot starve the driver's watchdog. Ignored with
    /// `--wait busy|yield` (spinning FIFO threads starve their core-mates and run into the
    /// kernel's RT throttling) and in lockstep (no deadlines; a
    /// saturated FIFO ring would starve the log writers).
    #[arg(long, default_value_t = DEFAULT_RT_PRIORITY, value_parser = clap::value_parser!(u8).range(0..=97))]
    pub rt_priority: u8,
    /// Spin window for `--wait spin-block` [µs].
    #[arg(long, default_value_t = 20)]
    pub spin_us: u64,
    /// CPU placement preset (overridden per process by --cpu-*). Default: `same-core`
    /// (`spread` with --low-latency).
    #[arg(long, value_enum)]
    pub placement: Option<Placement>,
    /// The benchmark's low-latency option: `--wait yield --placement spread` unless those are
    /// given. The lowest loop latency, but both cores spin at 100 % and the tails are longer
    /// (docs/benchmarks.md). Spinning without FIFO on two cores, a stage can lose its vCPU to
    /// the host while the simulated arm runs on; for long runs on a shared VM raise
    /// `safety.command_timeout_periods` to 100 (docs/running.md).
    #[arg(long)]
    pub low_latency: bool,
    /// Pin the driver to this core.
    #[arg(long)]
    pub cpu_driver: Option<usize>,
    /// Pin the estimator to this core.
    #[arg(long)]
    pub cpu_estimator: Option<usize>,
    /// Pin the controller to this core.
    #[arg(long)]
    pub cpu_controller: Option<usize>,
    /// Pin the topology's role ROLE to CORE (repeatable; any role of `--topology`).
    #[arg(long = "pin", value_name = "ROLE=CORE", value_parser = parse_pin)]
    pub pins: Vec<(String, usize)>,
    /// The loop's topology (TOML, see config/topology.toml): which processes make up the
    /// loop and how they connect. Default: driver, estimator, controller.
    #[arg(long, value_name = "FILE")]
    pub topology: Option<PathBuf>,
    /// iceoryx2 domain (resource prefix); separate runs with different domains are isolated.
    #[arg(long, default_value = "arm", value_parser = arm_ipc::parse_domain)]
    pub domain: String,
    /// The driver on the arm's side: `sim` (the simulated arm, `arm-driver-sim`), `udp` (the UDP
    /// bridge `arm-driver-udp` to the robot controller at `--driver-addr`), `ethercat` (CiA 402
    /// drives on the EtherCAT bus at `--driver-addr IFACE` or `[driver.ethercat] interface`,
    /// `arm-driver-ethercat`) or the path of any executable speaking the driver contract (it
    /// gets the same arguments as `arm-driver-sim`).
    #[arg(long, default_value = "sim")]
    pub driver: String,
    /// For `--driver udp`: the robot controller's UDP address (e.g. 127.0.0.1:30200). For
    /// `--driver ethercat`: the bus's network interface (e.g. eth1).
    #[arg(long, value_name = "ADDR")]
    pub driver_addr: Option<String>,
    /// Extra argument passed to the driver (repeatable).
    #[arg(long = "driver-arg", allow_hyphen_values = true)]
    pub driver_args: Vec<String>,
    /// Folder with the service binaries (default: next to this executable).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Skip the PNG plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Do not start the recorder (`arm-record`, which writes `run.mcap`).
    #[arg(long)]
    pub no_record: bool,
    /// Also start `arm-bridge` for each run: the loop on zenoh (loopback by default) and
    /// Foxglove's live WebSocket, stats in `bridge.json` (docs/beyond-one-machine.md).
    #[arg(long)]
    pub bridge: bool,
    /// Extra argument passed to the bridge (repeatable), e.g. `--bridge-arg=--rate=100`.
    #[arg(long = "bridge-arg", allow_hyphen_values = true, requires = "bridge")]
    pub bridge_args: Vec<String>,
    /// Stop each run after this many cycles, at least 1 (default: the scenario's duration).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub cycles: Option<u64>,
    /// Live parameter changes at given cycles (TOML, `[[change]] at_cycle, name, value`),
    /// made through `arm/params` before the driver starts; see `arm-param`.
    #[arg(long, value_name = "FILE")]
    pub param_script: Option<PathBuf>,
    /// Skip the preflight host-jitter measurement before the first real-time run.
    #[arg(long)]
    pub no_preflight: bool,
    /// Length of the preflight host-jitter measurement [s], > 0 and <= 60.
    #[arg(
        long,
        value_name = "SECONDS",
        default_value_t = 1.0,
        value_parser = parse_preflight_s,
        allow_negative_numbers = true
    )]
    pub preflight_s: f64,
    /// Run K arms of the scenario at once, each its own domain (`<domain>0`, `<domain>1`,
    /// ...), processes and results (`<out>/arm0`, ...); see docs/several-arms.md.
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u32).range(1..=64),
          conflicts_with_all = ["arms_from", "in_process", "bridge", "pins", "cpu_driver",
                                "cpu_estimator", "cpu_controller"])]
    pub arms: Option<u32>,
    /// One arm per scenario file (repeat: `--arm a.toml --arm b.toml`), run at once like
    /// `--arms`.
    #[arg(long = "arm", value_name = "FILE",
          conflicts_with_all = ["config", "in_process", "bridge", "pins", "cpu_driver",
                                "cpu_estimator", "cpu_controller"])]
    pub arms_from: Vec<PathBuf>,
    /// Several arms: `staggered` spreads the ticks of the arms sharing a core evenly over
    /// the period; `aligned` has every arm tick at the same instants.
    #[arg(long, value_enum, default_value_t = TickPhase::Staggered)]
    pub tick_phase: TickPhase,
    /// Several arms: how long after the launch of their processes the arms' first period
    /// starts, on the grid they share [s]; long enough for every arm to be up.
    #[arg(long, value_name = "SECONDS", value_parser = parse_start_margin)]
    pub start_margin_s: Option<f64>,
    /// One arm of a launch of several (set by that launch): its name, which prefixes its
    /// recording's topics.
    #[arg(long, hide = true, value_name = "NAME")]
    pub arm_name: Option<String>,
    /// The host jitter measured by the launch of several arms (JSON), instead of a preflight.
    #[arg(long, hide = true, value_name = "FILE")]
    pub host_jitter_from: Option<PathBuf>,
}

/// Where the ticks of arms that share a core fall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TickPhase {
    Staggered,
    Aligned,
}

/// `--start-margin-s`: seconds in [0.1, 60].
fn parse_start_margin(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.1..=60.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}`: a number of seconds from 0.1 to 60")),
    }
}

/// `--preflight-s`: a number of seconds in (0, 60].
fn parse_pin(s: &str) -> Result<(String, usize), String> {
    let (role, core) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected ROLE=CORE, e.g. estimator=1"))?;
    let core = core
        .parse()
        .map_err(|e| format!("{s:?}: the core {core:?} is not a number: {e}"))?;
    Ok((role.to_owned(), core))
}

fn parse_preflight_s(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("`{s}` is not a number of seconds"))?;
    if v > 0.0 && v <= 60.0 {
        Ok(v)
    } else {
        Err(format!("must be > 0 and <= 60 seconds, got {s}"))
    }
}

impl Args {
    /// Whether this is a launch of several arms (`--arms` or `--arm`).
    pub fn several_arms(&self) -> bool {
        self.arms.is_some() || !self.arms_from.is_empty()
    }

    /// `--topology` (or the default loop), checked as a whole, and checked against the
    /// priorities and pins asked for: every role's step must fit above `--rt-priority`, and
    /// `--pin` must name roles of the table.
    pub fn topology(&self) -> Result<Topology, TopologyError> {
        let t = match &self.topology {
            Some(path) => Topology::load(path)?,
            None => Topology::default_loop(),
        };
        let base = self.effective_rt_priority();
        if base > 0 && u16::from(base) + u16::from(t.max_priority_step()) > 99 {
            return Err(TopologyError(format!(
                "--rt-priority {base} plus the highest priority_step {} is above 99",
                t.max_priority_step()
            )));
        }
        if let Some((role, _)) = self.pins.iter().find(|(r, _)| t.role(r).is_none()) {
            let names: Vec<&str> = t.roles().iter().map(|r| r.name.as_str()).collect();
            return Err(TopologyError(format!(
                "--pin {role}=...: the topology has no role {role:?} (it has {names:?})"
            )));
        }
        Ok(t)
    }

    /// `--wait`, else `yield` for `--low-latency`, else the mode's default.
    pub fn wait_strategy(&self) -> WaitStrategy {
        self.wait
            .unwrap_or_else(|| default_wait(self.mode, self.low_latency))
    }

    /// `--placement`, else the default (`spread` with `--low-latency`, else `same-core`).
    pub fn placement(&self) -> Placement {
        self.placement
            .unwrap_or(default_placement(self.low_latency))
    }

    /// The SCHED_FIFO base priority the loop threads actually get: none for spinning waits
    /// (they would starve their core-mates) and in lockstep (no deadlines).
    pub fn effective_rt_priority(&self) -> u8 {
        let spinning = matches!(
            self.wait_strategy(),
            WaitStrategy::Busy | WaitStrategy::Yield
        );
        if spinning || self.mode == RunMode::Lockstep {
            0
        } else {
            self.rt_priority
        }
    }
}

/// The command-line spelling of a value (`lockstep`, `spin-block`, ...), as the services
/// parse it back.
pub fn value_name<T: ValueEnum>(v: &T) -> String {
    v.to_possible_value()
        .map(|v| v.get_name().to_owned())
        .unwrap_or_default()
}

#[cfg(test)]
pub(crate) fn parse(a: &[&str]) -> Args {
    Args::parse_from(std::iter::once("arm-launch").chain(a.iter().copied()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_per_mode_and_the_low_latency_shorthand() {
        let a = parse(&[]);
        assert_eq!(a.wait_strategy(), WaitStrategy::Futex);
        assert_eq!(a.placement(), Placement::SameCore);
        assert_eq!(a.rt_priority, DEFAULT_RT_PRIORITY);
        assert_eq!(
            parse(&["--mode", "lockstep"]).wait_strategy(),
            WaitStrategy::Yield
        );
        let ll = parse(&["--low-latency"]);
        assert_eq!(ll.wait_strategy(), WaitStrategy::Yield);
        assert_eq!(ll.placement(), Placement::Spread);
        // Explicit options win over the shorthand.
        let mixed = parse(&[
            "--low-latency",
            "--wait",
            "event",
            "--placement",
            "same-core",
        ]);
        assert_eq!(mixed.wait_strategy(), WaitStrategy::Event);
        assert_eq!(mixed.placement(), Placement::SameCore);
        assert_eq!(NdoSel::Both.settings(), [true, false]);
        assert_eq!(value_name(&WaitStrategy::SpinBlock), "spin-block");
    }

    #[test]
    fn preflight_options_and_rt_priority() {
        let a = parse(&[]);
        assert!(!a.no_preflight);
        assert_eq!(a.preflight_s, 1.0);
        assert_eq!(a.effective_rt_priority(), 20);
        assert_eq!(parse(&["--preflight-s", "60"]).preflight_s, 60.0);
        assert!(parse(&["--no-preflight"]).no_preflight);
        for bad in ["0", "-1", "60.5", "nan", "x"] {
            let e = Args::try_parse_from(["arm-launch", "--preflight-s", bad]).unwrap_err();
            assert_eq!(e.kind(), clap::error::ErrorKind::ValueValidation, "{bad}");
            assert!(e.to_string().contains("--preflight-s"), "{e}");
        }
        // Spinning waits and lockstep run ordinary, and so does their preflight.
        assert_eq!(parse(&["--low-latency"]).effective_rt_priority(), 0);
        assert_eq!(parse(&["--mode", "lockstep"]).effective_rt_priority(), 0);
        let help = <Args as clap::CommandFactory>::command()
            .render_long_help()
            .to_string();
        assert!(
            help.contains("Exit status:") && help.contains("  3    a run ended in the safe state")
        );
    }
}
