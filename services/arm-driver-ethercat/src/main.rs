//! `arm-driver-ethercat`: CiA 402 servo drives on EtherCAT in cyclic synchronous torque mode,
//! as a driver of the driver SDK (ethercrab as the MainDevice). Runs in place of
//! `arm-driver-sim`; estimator and controller do not change.
//!
//! ```text
//! arm-driver-ethercat [--interface IFACE] [SDK options]
//! ```
//!
//! The bus, the drives' positions and the unit scaling come from the scenario's
//! `[driver.ethercat]` (docs/ethercat.md). The raw socket needs `CAP_NET_RAW`.

mod arm;
mod bus;
mod startup;

use std::time::Duration;

use anyhow::{Context, Result};
use arm_cia402::scaling::Scaling;
use arm_driver::{driver_main, DriverArgs, DriverConfig};
use arm_ipc::RunMode;
use arm_schema::ethercat::{EthercatConfig, SyncMode};
use clap::Parser;

arm_ipc::counting_allocator!();

/// EtherCAT driver for CiA 402 drives (cyclic synchronous torque).
#[derive(Debug, Parser)]
#[command(name = "arm-driver-ethercat", version)]
struct Args {
    #[command(flatten)]
    driver: DriverArgs,
    /// The network interface of the bus, instead of `[driver.ethercat] interface`.
    #[arg(long, value_name = "IFACE")]
    interface: Option<String>,
    /// Benchmark instead of a run: bring the bus up, make N process-data exchanges one period
    /// apart (drives held SWITCHED ON, no torque), print the round trip's quantiles as one
    /// JSON line and exit.
    #[arg(long, value_name = "N")]
    round_trips: Option<u64>,
}

impl AsRef<DriverArgs> for Args {
    fn as_ref(&self) -> &DriverArgs {
        &self.driver
    }
}

fn open(args: &Args, config: &DriverConfig) -> Result<arm::EthercatArm> {
    let d = &args.driver;
    let text = match &d.common.config {
        Some(p) => std::fs::read_to_string(p)
            .with_context(|| format!("cannot read config {}", p.display()))?,
        None => arm_schema::config::PAPER_TWO_LINK_TOML.to_owned(),
    };
    let ecat = EthercatConfig::from_scenario_toml_or_default(&text).map_err(anyhow::Error::msg)?;
    ecat.validate(config.n())
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let interface = args
        .interface
        .clone()
        .or_else(|| ecat.interface.clone())
        .context("no interface: pass --interface or set [driver.ethercat] interface")?;
    let lockstep = d.common.mode == RunMode::Lockstep;
    let period = config.period();
    let mut frame_timeout = match ecat.frame_timeout_us {
        Some(us) => Duration::from_secs_f64(us * 1e-6),
        None => period,
    };
    if lockstep {
        // No deadline in lockstep but a stalled bus: as long as the SDK's stall timeout.
        frame_timeout = frame_timeout.max(Duration::from_secs_f64(d.stall_timeout_s.max(0.0)));
    }
    let joints = ecat
        .joints(config.n())
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // ethercrab's defaults (10 ms for an EEPROM read, 30 ms for a PDU) assume a master that
    // is never descheduled; start-up here tolerates a host that pauses the machine for tens of
    // milliseconds. The cyclic exchange has its own deadline (the frame timeout).
    let timeouts = ethercrab::Timeouts {
        pdu: Duration::from_millis(200),
        eeprom: Duration::from_millis(200),
        mailbox_echo: Duration::from_millis(500),
        mailbox_response: Duration::from_millis(2000),
        ..Default::default()
    };
    let mut bus = bus::Bus::open(&interface, timeouts)
        .with_context(|| format!("opening the EtherCAT bus on {interface}"))?;
    // Lockstep has no wall-clock rate for SYNC0 to follow.
    let sync = if lockstep { SyncMode::Sm } else { ecat.sync };
    let plan = startup::Plan {
        joints: &joints,
        sync,
        period,
        watchdog_ms: ecat.watchdog_ms,
        timeout: Duration::from_secs_f64(ecat.startup_timeout_ms * 1e-3),
    };
    let (group, infos) = startup::bring_up(&mut bus, &plan)?;
    let list: Vec<arm::Joint> = joints
        .iter()
        .zip(&infos)
        .map(|(j, info)| {
            arm::Joint::new(
                info,
                Scaling {
                    motor_counts_per_rev: j.motor_counts_per_rev,
                    link_counts_per_rev: j.link_counts_per_rev,
                    gear_ratio: j.gear_ratio.unwrap_or(1.0),
                    rated_torque_nm: info.rated_torque_nm,
                    motor_zero_counts: j.motor_zero_counts,
                    link_zero_counts: j.link_zero_counts,
                },
            )
        })
        .collect();
    for (i, (j, info)) in list.iter().zip(&infos).enumerate() {
        let peak = j.scaling.torque_nm(j.max_permille).abs();
        let limit = config.torque_limit()[i];
        if limit > peak {
            tracing::warn!(
                joint = i,
                drive_peak_nm = peak,
                safety_limit_nm = limit,
                drive = %info.name,
                "the drive saturates below safety.torque_limit_nm: commands beyond its peak \
                 are applied at the peak (and reported so)"
            );
        }
    }
    // A drive takes a few of its cycles from SWITCHED ON (or from a quick stop) to OPERATION
    // ENABLED; 100 ms of ticks is generous for a real one.
    let grace = ((0.1 / config.dt()).ceil() as u64).max(8);
    let mut arm = arm::EthercatArm::new(bus, group, list, frame_timeout, grace);
    arm.lockstep_dt = lockstep.then(|| config.dt());
    arm.walk(arm_cia402::state::Goal::SwitchedOn, period, plan.timeout)
        .context("readying the drives (CiA 402: to SWITCHED ON)")?;
    tracing::info!(
        %interface,
        drives = config.n(),
        distributed_clocks = arm.dc(),
        frame_timeout_us = frame_timeout.as_secs_f64() * 1e6,
        "bus in OP, drives SWITCHED ON (enabled at the first tick)"
    );
    Ok(arm)
}

/// `--round-trips N`: the bus alone, measured.
fn round_trips(args: &Args, n: u64) -> Result<()> {
    let config =
        DriverConfig::load(args.driver.common.config.as_deref()).context("loading the scenario")?;
    let mut arm = open(args, &config)?;
    arm.round_trips(n, config.period())
        .context("exchanging process data")?;
    let fields: Vec<String> = arm
        .bus_counters()
        .iter()
        .map(|(k, v)| format!("\"{k}\":{v}"))
        .collect();
    println!("{{{}}}", fields.join(","));
    arm_driver::Driver::shutdown(&mut arm).context("shutting the drives down")?;
    Ok(())
}

fn main() {
    let args = Args::parse();
    if let Some(n) = args.round_trips {
        arm_ipc::init_tracing();
        if let Err(e) = round_trips(&args, n) {
            eprintln!("arm-driver-ethercat: error: {e:#}");
            std::process::exit(1);
        }
        return;
    }
    driver_main::<Args, _>(open);
}
