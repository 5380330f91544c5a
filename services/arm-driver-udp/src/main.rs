//! `arm-driver-udp`: the UDP bridge to a robot controller, as a driver of the driver SDK.
//! Runs in place of `arm-driver-sim`; estimator and controller do not change.
//!
//! ```text
//! arm-driver-udp --robot-addr 127.0.0.1:PORT [--robot-timeout-ms MS] [SDK options]
//! ```
//!
//! The shared key and the sequence window come from the scenario's `[driver.udp]`.

mod bridge;

use std::net::{SocketAddr, ToSocketAddrs};
use std::time::Duration;

use anyhow::{Context, Result};
use arm_driver::{driver_main, DriverArgs, DriverConfig};
use arm_ipc::RunMode;
use bridge::{BridgeConfig, UdpArm};
use clap::Parser;

arm_ipc::counting_allocator!();

/// UDP bridge to a robot controller speaking the FJR1 datagram protocol
/// (docs/udp-protocol.md).
#[derive(Debug, Parser)]
#[command(name = "arm-driver-udp", version)]
struct Args {
    #[command(flatten)]
    driver: DriverArgs,
    /// Address of the robot controller (host:port).
    #[arg(long, value_name = "ADDR")]
    robot_addr: String,
    /// Longest wait for the robot's next STATE before the run stops with a driver fault
    /// [ms] (default: 20 periods, at least 20 ms; in lockstep at least --stall-timeout-s).
    #[arg(long, value_name = "MS")]
    robot_timeout_ms: Option<f64>,
}

impl AsRef<DriverArgs> for Args {
    fn as_ref(&self) -> &DriverArgs {
        &self.driver
    }
}

fn resolve(addr: &str) -> Result<SocketAddr> {
    addr.to_socket_addrs()
        .with_context(|| format!("resolving --robot-addr {addr:?} (expected host:port)"))?
        .next()
        .with_context(|| format!("--robot-addr {addr:?} resolves to no address"))
}

fn main() {
    driver_main::<Args, _>(|args: &Args, config: &DriverConfig| -> Result<UdpArm> {
        let d = &args.driver;
        let lockstep = d.common.mode == RunMode::Lockstep;
        let period = config.dt();
        let mut timeout = match args.robot_timeout_ms {
            Some(ms) if ms.is_finite() && ms > 0.0 => Duration::from_secs_f64(ms * 1e-3),
            Some(ms) => anyhow::bail!("--robot-timeout-ms must be > 0, got {ms}"),
            None => Duration::from_secs_f64((20.0 * period).max(0.020)),
        };
        if lockstep {
            timeout = timeout.max(Duration::from_secs_f64(d.stall_timeout_s.max(0.0)));
        }
        let robot_addr = resolve(&args.robot_addr)?;
        let link = arm_udp::link::load(d.common.config.as_deref(), None)?;
        if link.key.is_none() {
            tracing::warn!(
                "no [driver.udp] key_file: datagrams are not authenticated, the link to the \
                 robot must be trusted and isolated (docs/udp-protocol.md)"
            );
        }
        let cfg = BridgeConfig {
            robot_addr,
            n_links: config.n(),
            rate_hz: config.rate_hz(),
            lockstep,
            read_timeout: timeout,
            hello_attempts: 5,
            hello_timeout: Duration::from_millis(200),
            key: link.key,
            seq_window: link.seq_window,
        };
        UdpArm::connect(&cfg).context("opening the session with the robot")
    });
}
