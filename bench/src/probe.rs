//! Where the allocations of a cycle come from: heap allocations per call of each operation a
//! service's cycle performs, counted by the `arm-bench` binary's counting allocator after a
//! warm-up, on a private node of the benchmark's domain; and how long an iceoryx2 listener's
//! timed wait really blocks when nothing arrives.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use arm_ipc::{create_node, monotonic_ns, stop_requested, SampleRx, SampleTx, WaitConfig};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::Node;
use serde::{Deserialize, Serialize};
use shared_types::{open_sample_service, open_wake_service, Ipc, SensorSample, TorqueCommand};
use stats_alloc::INSTRUMENTED_SYSTEM;

use crate::role::write_json;

/// Arguments of `arm-bench alloc-probe`.
#[derive(Debug, Clone, clap::Args)]
pub struct ProbeArgs {
    /// iceoryx2 domain to open the probe's services in.
    #[arg(long)]
    pub domain: String,
    /// Calls per operation.
    #[arg(long, default_value_t = 1000)]
    pub rounds: u64,
    /// Result file (JSON).
    #[arg(long)]
    pub result: PathBuf,
}

fn allocs() -> u64 {
    INSTRUMENTED_SYSTEM.stats().allocations as u64
}

/// Allocations per call of `f`, averaged over `rounds` calls after 10 warm-up calls.
fn per_call(rounds: u64, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..10 {
        f()?;
    }
    let a0 = allocs();
    for _ in 0..rounds {
        f()?;
    }
    Ok((allocs() - a0) as f64 / rounds as f64)
}

/// Runs the probe and writes `{operation: allocations per call}`.
pub fn run_probe(args: &ProbeArgs) -> Result<()> {
    let (node, _) = create_node(&args.domain, "bench-probe").context("creating the node")?;
    let n = args.rounds.max(1);
    let mut out: BTreeMap<String, f64> = BTreeMap::new();
    let timed = iceoryx2_ports(&node, n, &mut out)?;
    endpoints(&node, n, &mut out)?;
    out.insert(
        "arm_ipc::stop_requested".into(),
        per_call(n, || {
            std::hint::black_box(stop_requested());
            Ok(())
        })?,
    );
    out.insert(
        "arm_ipc::monotonic_ns".into(),
        per_call(n, || {
            std::hint::black_box(monotonic_ns());
            Ok(())
        })?,
    );
    write_json(
        &args.result,
        &ProbeResult {
            allocs_per_call: out,
            timed_wait_actual: timed,
        },
    )
}

/// An iceoryx2 error as an `anyhow` one (they are `Debug` only).
fn ix2(e: &dyn std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("{e:?}")
}

/// The bare iceoryx2 ports' operations; returns how long their listener's timed waits took.
fn iceoryx2_ports(
    node: &Node<Ipc>,
    n: u64,
    out: &mut BTreeMap<String, f64>,
) -> Result<BTreeMap<String, TimedWait>> {
    let svc = open_sample_service::<TorqueCommand>(node)?;
    let wake = open_wake_service::<TorqueCommand>(node)?;
    let publisher = svc.publisher_builder().create().map_err(|e| ix2(&e))?;
    let subscriber = svc.subscriber_builder().create().map_err(|e| ix2(&e))?;
    let notifier = wake.notifier_builder().create().map_err(|e| ix2(&e))?;
    let listener = wake.listener_builder().create().map_err(|e| ix2(&e))?;
    out.insert(
        "iceoryx2 Publisher::loan_uninit + drop".into(),
        per_call(n, || {
            drop(publisher.loan_uninit().map_err(|x| ix2(&x))?);
            Ok(())
        })?,
    );
    out.insert(
        "iceoryx2 loan_uninit + write_payload + send + receive".into(),
        per_call(n, || {
            let s = publisher.loan_uninit().map_err(|x| ix2(&x))?;
            s.write_payload(TorqueCommand::default())
                .send()
                .map_err(|x| ix2(&x))?;
            drop(subscriber.receive().map_err(|x| ix2(&x))?);
            Ok(())
        })?,
    );
    out.insert(
        "iceoryx2 Subscriber::receive (nothing pending)".into(),
        per_call(n, || {
            drop(subscriber.receive().map_err(|x| ix2(&x))?);
            Ok(())
        })?,
    );
    out.insert(
        "std::thread::yield_now".into(),
        per_call(n, || {
            std::thread::yield_now();
            Ok(())
        })?,
    );
    out.insert(
        "iceoryx2 Notifier::notify + Listener::try_wait".into(),
        per_call(n, || {
            notifier.notify().map_err(|x| ix2(&x))?;
            listener.try_wait(|_| {}).map_err(|x| ix2(&x))?;
            Ok(())
        })?,
    );
    let timed = timed_waits(&listener)?;
    out.insert(
        "iceoryx2 Listener::timed_wait (50 µs, nothing pending)".into(),
        per_call(10, || {
            listener
                .timed_wait(|_| {}, Duration::from_micros(50))
                .map_err(|x| ix2(&x))?;
            Ok(())
        })?,
    );
    Ok(timed)
}

/// How long a timed wait with nothing pending really takes (the unix-datagram event
/// backend sets SO_RCVTIMEO, which the kernel rounds up to whole jiffies), five of each.
fn timed_waits(listener: &Listener<Ipc>) -> Result<BTreeMap<String, TimedWait>> {
    listener.try_wait(|_| {}).map_err(|x| ix2(&x))?;
    let mut timed = BTreeMap::new();
    for us in [50u64, 100, 200, 500, 1000] {
        let mut worst = Duration::ZERO;
        let mut total = Duration::ZERO;
        for _ in 0..5 {
            let t = std::time::Instant::now();
            listener
                .timed_wait(|_| {}, Duration::from_micros(us))
                .map_err(|x| ix2(&x))?;
            let d = t.elapsed();
            worst = worst.max(d);
            total += d;
        }
        timed.insert(
            format!("{us}"),
            TimedWait {
                mean_us: total.as_secs_f64() * 1e6 / 5.0,
                max_us: worst.as_secs_f64() * 1e6,
            },
        );
    }
    Ok(timed)
}

/// The service library's endpoints, as the services use them.
fn endpoints(node: &Node<Ipc>, n: u64, out: &mut BTreeMap<String, f64>) -> Result<()> {
    let mut tx = SampleTx::<SensorSample>::open(node)?;
    let mut rx = SampleRx::<SensorSample>::open(node, WaitConfig::default())?;
    out.insert(
        "arm_ipc SampleTx::send_with + SampleRx::recv (sample ready)".into(),
        per_call(n, || {
            tx.send_with(|s| s.t_publish_ns = 1)?;
            rx.recv(Duration::from_millis(10))?;
            Ok(())
        })?,
    );
    out.insert(
        "arm_ipc SampleRx::recv (nothing ready, event wait 50 µs)".into(),
        per_call(10, || {
            rx.recv(Duration::from_micros(50))?;
            Ok(())
        })?,
    );
    Ok(())
}

/// Actual duration of `Listener::timed_wait(T)` with nothing pending.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct TimedWait {
    /// Mean over 5 waits \[µs\].
    pub mean_us: f64,
    /// Longest of 5 waits \[µs\].
    pub max_us: f64,
}

/// What `arm-bench alloc-probe` reports.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct ProbeResult {
    /// Heap allocations per call, by operation.
    pub allocs_per_call: BTreeMap<String, f64>,
    /// Requested timeout \[µs\] → actual duration of an iceoryx2 listener's timed wait.
    pub timed_wait_actual: BTreeMap<String, TimedWait>,
}
