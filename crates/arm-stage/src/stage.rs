//! The skeleton every stage between the driver's samples and its commands shares (today the
//! estimator and the controller): a [`Stage`] says what one cycle computes, [`stage_main`]
//! runs it as a process. A new stage is a new `Stage` impl and a `main` calling
//! `stage_main`; nothing here changes.
//!
//! One cycle of [`StageRunner`]:
//! 1. receive the next input (the `--wait` strategy, in 100 ms slices);
//! 2. check its header ([`check_header`]): a refused sample is counted (`refused_inputs`) and
//!    skipped, the first refusal logged with its reason. Refusals with no accepted sample in
//!    between for longer than the peer timeout stop the stage (`contract_violation`, exit
//!    code 1): a peer speaking another contract version or link count does not heal;
//! 3. the driver's final sample ([`Stage::is_final`], `FLAG_STOPPING`): stop
//!    (`driver_finished`);
//! 4. sequence numbers: gaps count as lost samples; a sequence that goes back, or the first
//!    sample after the driver was lost, means a new driver: [`Stage::reset`];
//! 5. a live parameter change that is due ([`crate::params`]: at its cycle, or when the
//!    upstream stage's samples carry its epoch) is swapped in ([`Stage::retune`]);
//! 6. [`Stage::step`] straight into the loaned output sample, stamped with the receive
//!    time, the step's compute time and the publish time, then sent. A failed loan, send or
//!    wake-up notify is counted (`send_failures`, the first one logged) and the loop goes on;
//!    a step whose loan failed runs on a scratch sample, so the stage's state still follows
//!    every input;
//! 7. the log row, after the send so that logging never delays the hand-off: waiting for
//!    room in lockstep (no row lost), never waiting in realtime (a full queue drops and
//!    counts).
//!
//! The peer watch, on a receive timeout, is one behaviour for every stage:
//! - before its first input a stage waits indefinitely (the launcher starts it first);
//! - a stage fed by another stage (the controller, fed by the estimator) stops when that
//!   stage's publisher has left (`upstream_finished`): the feeding stage stops after the
//!   driver's final sample or the driver's loss, and this one follows it;
//! - after no input for the peer timeout (`--driver-timeout-s`, `--peer-timeout-s`) it asks
//!   iceoryx2's node registry about the driver. Dead, or gone without a final sample:
//!   `--on-driver-loss stop` stops (`driver_lost`, exit code 0); `wait` says so once and
//!   waits, and the next input starts over as in 4.
//!
//! Every exit after set-up (final sample, signal, driver lost, upstream finished, contract
//! violation, receive failure) writes `<log_dir>/<role>_summary.json` ([`StageSummary`]). Exit
//! code 1 for a contract violation, a failed receive, log or summary write, and a failed
//! set-up (which writes no summary: no loop ran).
//!
//! The cycle allocates nothing: histogram, log queue and ports exist before the loop, the
//! step writes into iceoryx2's shared memory, stop details for the ordinary ends are
//! static strings, and a live change arrives built (its old state leaves to be dropped on
//! the parameter thread).

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fmt::Display;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use arm_schema::{Role, StageSummary, StopReason};
use iceoryx2::prelude::Node;
use shared_types::{check_header, Contract, ContractError, Ipc, StateEstimate, TorqueCommand};
use tracing::{error, info, warn};

use crate::params::{LoopSide, ParamServer, ParamServerError, ParamSet};
use crate::records::StageRow;
use arm_ipc::{
    create_node, driver_liveness, init_tracing, monotonic_ns, pin_to_cpu, set_realtime_priority,
    CommonArgs, CsvLog, CsvLogError, DriverLiveness, EndpointOpenError, LatencyRecorder, LoopMeter,
    NodeSetupError, OnDriverLoss, PinError, RecvError, RunMode, SampleRx, SampleTx, SendError,
};

/// Longest single receive wait: the peer watch runs at least this often.
const RECV_SLICE: Duration = Duration::from_millis(100);

/// Rows the CSV log queue holds (8 s at 1 kHz).
const LOG_CAPACITY: usize = 8192;

/// An output sample of a stage: the stamps the stage loop writes around [`Stage::step`].
pub trait StageOutput: Contract {
    /// Sets when the input was received, how long the step took and when this sample is
    /// published (all `CLOCK_MONOTONIC` \[ns\]).
    fn stamp(&mut self, t_receive_ns: u64, compute_ns: u64, t_publish_ns: u64);
}

impl StageOutput for StateEstimate {
    fn stamp(&mut self, t_receive_ns: u64, compute_ns: u64, t_publish_ns: u64) {
        self.t_receive_ns = t_receive_ns;
        self.compute_ns = compute_ns;
        self.t_publish_ns = t_publish_ns;
    }
}

impl StageOutput for TorqueCommand {
    fn stamp(&mut self, t_receive_ns: u64, compute_ns: u64, t_publish_ns: u64) {
        self.t_receive_ns = t_receive_ns;
        self.compute_ns = compute_ns;
        self.t_publish_ns = t_publish_ns;
    }
}

/// What one stage computes per input sample, free of IPC (unit-testable, and reusable by
/// anything that feeds it samples, like the driver checker).
pub trait Stage {
    /// The contract type it receives.
    type Input: Contract;
    /// The contract type it publishes, one per accepted input.
    type Output: StageOutput;
    /// Its CSV log row (`<role>.csv`).
    type Row: StageRow;
    /// Its role: node name, log and summary file names.
    const ROLE: Role;
    /// Who publishes its input: the driver, or another stage (see the module docs).
    const UPSTREAM: Role;
    /// What it waits for, in words (`"sensor samples"`), for the log.
    const INPUT_NAME: &'static str;

    /// Links n it is configured for (inputs must say the same).
    fn n(&self) -> usize;

    /// Whether `input` is the driver's final sample (the stage then stops without a step).
    fn is_final(input: &Self::Input) -> bool {
        let _ = input;
        false
    }

    /// One cycle: computes the answer to `input` into `output` (header, data, flags; the
    /// loop adds the time stamps) and returns the log row (its compute time left 0). Must
    /// not allocate. `output` starts as `Output::default()`.
    fn step(&mut self, input: &Self::Input, output: &mut Self::Output) -> Self::Row;

    /// A new driver started: forget everything learnt from the previous one's samples.
    /// Counters for the summary keep counting.
    fn reset(&mut self);

    /// Inputs the maths flagged invalid (non-finite values) since start, resets included.
    fn invalid_inputs(&self) -> u64;

    /// Stage-specific counters for the summary (called once, after the loop).
    fn counters(&self) -> BTreeMap<String, u64> {
        BTreeMap::new()
    }

    /// Its live parameters (`arm/params`, see [`crate::params`]).
    type Params: ParamSet;

    /// The values it runs with now: where the chain of live changes starts.
    fn params(&self) -> Self::Params;

    /// Swaps a prepared change in, at a cycle boundary; `tuning` gets the old state back (to
    /// be dropped off the loop). Must not allocate, and must carry the state over (the
    /// estimate, the last command), so that nothing jumps at the switch. A change whose
    /// basis the stage no longer has (a goal planned on a reference the loop left since) is
    /// declined with the reason, and the stage keeps what it has; every stage must decide
    /// alike from what it saw, so that they stay at the same values.
    fn retune(
        &mut self,
        tuning: &mut <Self::Params as ParamSet>::Tuning,
    ) -> Result<(), &'static str>;

    /// When changes take effect: `None` at their cycle (the estimator, fed by the driver);
    /// `Some(epoch)` of the input for a stage that follows its upstream stage's changes
    /// (the controller switches at the first estimate computed with the change).
    fn upstream_epoch(input: &Self::Input) -> Option<u32> {
        let _ = input;
        None
    }
}

/// What a topology beyond the default loop renames for a stage (`arm-launch` passes what
/// differs from the default loop's row, see `config/topology.toml`); each is the stage's own
/// ([`Stage::ROLE`], its contract types' services) when not given. Flatten it into a stage
/// binary's arguments.
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct StageArgs {
    /// The role's name in the topology (its summary's `role`).
    #[arg(long, value_name = "NAME")]
    pub role_name: Option<String>,
    /// The service it subscribes to.
    #[arg(long, value_name = "SERVICE")]
    pub input_service: Option<String>,
    /// The service it publishes on.
    #[arg(long, value_name = "SERVICE")]
    pub output_service: Option<String>,
    /// Its iceoryx2 node name.
    #[arg(long, value_name = "NAME")]
    pub node_name: Option<String>,
    /// Its CSV log's file name in `--log-dir`.
    #[arg(long, value_name = "FILE")]
    pub log_name: Option<String>,
    /// Its summary's file name in `--log-dir`.
    #[arg(long, value_name = "FILE")]
    pub summary_name: Option<String>,
}

/// A stage's names, resolved once at start-up.
#[derive(Debug, Clone)]
struct Names {
    role: String,
    input: &'static str,
    output: &'static str,
    node: String,
    log: String,
    summary: String,
}

impl Names {
    fn of<S: Stage>(a: &StageArgs) -> Result<Self, StageError> {
        let role = a
            .role_name
            .clone()
            .unwrap_or_else(|| S::ROLE.as_str().to_owned());
        for (what, v) in [
            ("--log-name", &a.log_name),
            ("--summary-name", &a.summary_name),
        ] {
            if v.as_deref()
                .is_some_and(|f| f.is_empty() || f.contains('/') || f.starts_with('.'))
            {
                return Err(StageError::Names(format!(
                    "{what} {v:?} must be a plain file name in --log-dir"
                )));
            }
        }
        // Leaked once: the endpoints' errors name services as `&'static str`.
        let leak = |s: &Option<String>, own: &'static str| -> &'static str {
            s.clone().map_or(own, |s| Box::leak(s.into_boxed_str()))
        };
        Ok(Self {
            input: leak(&a.input_service, S::Input::SERVICE),
            output: leak(&a.output_service, S::Output::SERVICE),
            node: a
                .node_name
                .clone()
                .unwrap_or_else(|| S::ROLE.node_prefix().to_owned()),
            log: a
                .log_name
                .clone()
                .unwrap_or_else(|| format!("{}.csv", S::ROLE.as_str())),
            summary: a
                .summary_name
                .clone()
                .unwrap_or_else(|| format!("{}_summary.json", S::ROLE.as_str())),
            role,
        })
    }
}

/// The stage loop's own options (each binary names its peer timeout option itself).
#[derive(Debug, Clone, PartialEq)]
pub struct StageOptions {
    /// No input for this long \[s\]: look at the driver's liveness. Also how long inputs
    /// may keep being refused before the stage stops.
    pub peer_timeout_s: f64,
    /// What to do when the driver is lost.
    pub on_driver_loss: OnDriverLoss,
    /// Its names, where a topology renames them.
    pub names: StageArgs,
}

impl StageOptions {
    /// Options with peer timeout `peer_timeout_s` \[s\] and driver-loss policy.
    pub const fn new(peer_timeout_s: f64, on_driver_loss: OnDriverLoss) -> Self {
        Self {
            peer_timeout_s,
            on_driver_loss,
            names: StageArgs {
                role_name: None,
                input_service: None,
                output_service: None,
                node_name: None,
                log_name: None,
                summary_name: None,
            },
        }
    }

    /// These options with the names a topology gives the stage.
    pub fn with_names(mut self, names: StageArgs) -> Self {
        self.names = names;
        self
    }
}

/// A stage failed to set up (no loop ran, no summary written).
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A name given on the command line cannot be used.
    #[error("{0}")]
    Names(String),
    /// `--cpu` could not be honoured.
    #[error("pinning to the requested CPU: {0}")]
    Pin(#[from] PinError),
    /// The iceoryx2 node could not be created.
    #[error("creating the iceoryx2 node: {0}")]
    Node(#[from] NodeSetupError),
    /// An input or output port could not be opened.
    #[error("opening {service}: {source}")]
    Endpoint {
        /// The service.
        service: &'static str,
        /// Why.
        source: EndpointOpenError,
    },
    /// The CSV log could not be created.
    #[error(transparent)]
    Log(#[from] CsvLogError),
    /// The latency histogram could not be allocated.
    #[error("allocating the compute-time histogram: {0}")]
    Histogram(#[from] hdrhistogram::CreationError),
    /// The live-parameter server could not start.
    #[error(transparent)]
    Params(#[from] ParamServerError),
}

/// How a stage's run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct StageOutcome {
    /// The summary, as written to `<log_dir>/<role>_summary.json` (with a `--log-dir`).
    pub summary: StageSummary,
    /// Why the process should exit non-zero (`None`: a clean end).
    pub failure: Option<String>,
}

/// Runs stage `S` as a process: logging, the task from `build` (loading its config; an
/// error exits 1 with the message), set-up, the loop, the summary. Returns the exit code.
pub fn stage_main<S: Stage, E: Display>(
    common: &CommonArgs,
    options: StageOptions,
    build: impl FnOnce() -> Result<S, E>,
) -> ExitCode {
    init_tracing();
    let fail = |msg: &dyn Display| {
        error!("{msg}");
        eprintln!("{}: error: {msg}", S::ROLE.node_prefix());
        ExitCode::FAILURE
    };
    let task = match build() {
        Ok(t) => t,
        Err(e) => return fail(&format_args!("{e:#}")),
    };
    let runner = match StageRunner::open(task, common, options) {
        Ok(r) => r,
        Err(e) => return fail(&e),
    };
    match runner.run().failure {
        None => ExitCode::SUCCESS,
        Some(f) => fail(&f),
    }
}

/// Why the loop ended.
#[derive(Debug)]
struct Exit {
    reason: StopReason,
    detail: Cow<'static, str>,
}

impl Exit {
    fn new(reason: StopReason, detail: impl Into<Cow<'static, str>>) -> Self {
        Self {
            reason,
            detail: detail.into(),
        }
    }

    /// Ends that are failures of the process (exit code 1).
    fn is_failure(&self) -> bool {
        matches!(
            self.reason,
            StopReason::ContractViolation | StopReason::ReceiveFailed
        )
    }
}

/// Counters of the loop, for the summary.
#[derive(Debug, Default, Clone, Copy)]
struct Counts {
    cycles: u64,
    refused: u64,
    send_failures: u64,
    notify_failures: u64,
}

/// Sequence numbers of the inputs: lost samples and restarts.
#[derive(Debug, Default)]
struct Sequence {
    expected: Option<u64>,
    lost: u64,
}

impl Sequence {
    /// Takes input number `k`; `new_driver` forces a restart. True if a new driver's run
    /// starts here (the sequence went back, or was forced).
    fn next(&mut self, k: u64, new_driver: bool) -> bool {
        let restart = new_driver || self.expected.is_some_and(|e| k.saturating_add(1) < e);
        if restart {
            self.expected = None;
        }
        if let Some(e) = self.expected {
            self.lost += k.saturating_sub(e);
        }
        self.expected = Some(k.saturating_add(1));
        restart
    }
}

/// Refused inputs, and how long they have been refused without a good one in between.
#[derive(Debug, Default)]
struct Refusals {
    streak_since: Option<Instant>,
    last: Option<ContractError>,
}

impl Refusals {
    fn refuse(&mut self, e: ContractError, now: Instant) {
        self.streak_since.get_or_insert(now);
        self.last = Some(e);
    }

    fn accept(&mut self) {
        self.streak_since = None;
    }

    /// The refusal, if every input for longer than `timeout_s` was refused.
    fn persistent(&self, now: Instant, timeout_s: f64) -> Option<ContractError> {
        let since = self.streak_since?;
        (now.duration_since(since).as_secs_f64() > timeout_s)
            .then_some(self.last)
            .flatten()
    }
}

/// What the peer watch does on a receive timeout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Watch {
    /// Nothing to check yet.
    Nothing,
    /// The feeding stage left: stop.
    UpstreamLeft,
    /// No input for the peer timeout: ask about the driver.
    CheckDriver,
}

/// The peer watch's decision (see the module docs).
#[derive(Debug)]
struct PeerWatch {
    /// An input arrived since start.
    seen: bool,
    /// The driver was lost and `--on-driver-loss wait` waits for another.
    waiting: bool,
    last_input: Instant,
}

impl PeerWatch {
    fn heard(&mut self, now: Instant) {
        self.seen = true;
        self.last_input = now;
    }

    fn judge(
        &self,
        upstream: Role,
        upstream_publishers: usize,
        idle_s: f64,
        timeout_s: f64,
    ) -> Watch {
        if !self.seen {
            Watch::Nothing
        } else if upstream != Role::Driver && upstream_publishers == 0 {
            Watch::UpstreamLeft
        } else if self.waiting || idle_s <= timeout_s {
            Watch::Nothing
        } else {
            Watch::CheckDriver
        }
    }
}

/// A stage's process: ports, log, counters and the loop (see the module docs).
pub struct StageRunner<S: Stage> {
    task: S,
    options: StageOptions,
    names: Names,
    n: usize,
    lockstep: bool,
    rt_priority: u8,
    log_dir: Option<PathBuf>,
    node: Node<Ipc>,
    rx: SampleRx<S::Input>,
    tx: SampleTx<S::Output>,
    log: Option<CsvLog<S::Row>>,
    compute: LatencyRecorder,
    /// Where a step goes whose output sample could not be loaned.
    scratch: S::Output,
    counts: Counts,
    seq: Sequence,
    refusals: Refusals,
    watch: PeerWatch,
    params: ParamServer,
    retune: LoopSide<<S::Params as ParamSet>::Tuning>,
    /// Test hook: allocate once per cycle (`--alloc-per-cycle-for-test`).
    alloc_for_test: bool,
}

impl<S: Stage> std::fmt::Debug for StageRunner<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StageRunner")
            .field("role", &S::ROLE)
            .field("n", &self.n)
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

impl<S: Stage> StageRunner<S> {
    /// Pins the process, creates the node, subscribes to the input, then opens the output
    /// (a driver takes the last stage's publisher as "ready", so the subscriber must exist
    /// by then) and the CSV log.
    pub fn open(task: S, common: &CommonArgs, options: StageOptions) -> Result<Self, StageError> {
        let names = Names::of::<S>(&options.names)?;
        pin_to_cpu(common.cpu)?;
        let (node, _) = create_node(&common.domain, &names.node)?;
        let rx = SampleRx::open_at(&node, names.input, common.wait_config()).map_err(|source| {
            StageError::Endpoint {
                service: names.input,
                source,
            }
        })?;
        let mut tx =
            SampleTx::open_at(&node, names.output).map_err(|source| StageError::Endpoint {
                service: names.output,
                source,
            })?;
        if !common.fail_sends_for_test.is_empty() {
            tx.fail_sends_for_test(common.fail_sends_for_test.clone());
        }
        let n = task.n();
        // Before the loop thread raises its priority: the server thread stays an ordinary
        // one on this core, preempted by the loop.
        let (params, retune) = ParamServer::spawn(&common.domain, S::ROLE, task.params())?;
        let log = match &common.log_dir {
            Some(dir) => Some(CsvLog::create(
                dir.join(&names.log),
                &S::Row::header(n),
                S::Row::format,
                LOG_CAPACITY,
            )?),
            None => None,
        };
        Ok(Self {
            task,
            options,
            names,
            n,
            lockstep: common.mode == RunMode::Lockstep,
            rt_priority: common.rt_priority,
            log_dir: common.log_dir.clone(),
            node,
            rx,
            tx,
            log,
            compute: LatencyRecorder::new()?,
            scratch: S::Output::default(),
            counts: Counts::default(),
            seq: Sequence::default(),
            refusals: Refusals::default(),
            watch: PeerWatch {
                seen: false,
                waiting: false,
                last_input: Instant::now(),
            },
            params,
            retune,
            alloc_for_test: common.alloc_per_cycle_for_test,
        })
    }

    /// Runs the loop under the requested scheduling until a stop, then writes the summary.
    pub fn run(mut self) -> StageOutcome {
        info!(
            n = self.n,
            "{} waiting for {}",
            S::ROLE.as_str(),
            S::INPUT_NAME
        );
        set_realtime_priority(Some(self.rt_priority));
        // What iceoryx2 allocates per loan, measured on this (the loop's) thread and
        // publisher: the summary subtracts it from the loop's count.
        let allocs_per_loan = self.tx.measure_loan_allocations(16, 64);
        let meter = LoopMeter::start();
        let exit = self.run_loop();
        self.finish(exit, &meter, allocs_per_loan)
    }

    fn run_loop(&mut self) -> Exit {
        loop {
            let exit = match self.rx.recv(RECV_SLICE) {
                Ok(Some(input)) => self.on_input(&input),
                Ok(None) => self.on_idle(),
                Err(RecvError::Stop) => Some(Exit::new(StopReason::Signal, "SIGINT/SIGTERM")),
                Err(e) => Some(Exit::new(
                    StopReason::ReceiveFailed,
                    format!("receiving {}: {e}", S::Input::SERVICE),
                )),
            };
            if let Some(exit) = exit {
                return exit;
            }
        }
    }

    /// Steps 2 to 7 of the module docs for one received sample.
    fn on_input(&mut self, input: &S::Input) -> Option<Exit> {
        let t_rx = monotonic_ns();
        let now = Instant::now();
        self.watch.heard(now);
        if let Err(e) = check_header(input.header(), self.n) {
            return self.refuse(e, now);
        }
        self.refusals.accept();
        if S::is_final(input) {
            return Some(Exit::new(
                StopReason::DriverFinished,
                "the driver sent its final sample",
            ));
        }
        let k = input.header().seq;
        if self.seq.next(k, self.watch.waiting) {
            info!(
                seq = k,
                "driver samples (re)started: {} reset",
                S::ROLE.as_str()
            );
            self.task.reset();
            self.watch.waiting = false;
        }
        // Live changes take effect here, between two cycles.
        while let Some(mut change) = self.retune.due(k, S::upstream_epoch(input)) {
            let outcome = if change.exact_cycle && change.at_cycle != k {
                // Both stages see the same k here (the controller takes the change with the
                // first estimate of its epoch, the estimator's k), so both decline.
                Err("it reached the loop after its cycle")
            } else {
                self.task.retune(&mut change.tuning)
            };
            self.retune
                .applied(change, k, input.sim_time_s(), outcome.err());
        }
        self.cycle(input, t_rx, k);
        self.retune.cycle_done(k);
        None
    }

    /// Counts a refused input; stops once refusals have lasted the peer timeout.
    fn refuse(&mut self, e: ContractError, now: Instant) -> Option<Exit> {
        self.counts.refused += 1;
        if self.counts.refused == 1 {
            warn!(
                "refusing {} samples: {e} (counted and skipped; stopping if none is accepted \
                 for {} s)",
                S::Input::SERVICE,
                self.options.peer_timeout_s
            );
        }
        self.refusals.refuse(e, now);
        self.contract_exit(now)
    }

    fn contract_exit(&self, now: Instant) -> Option<Exit> {
        let e = self.refusals.persistent(now, self.options.peer_timeout_s)?;
        Some(Exit::new(
            StopReason::ContractViolation,
            format!(
                "refusing {} samples: {e} ({} refused, none accepted for {} s)",
                S::Input::SERVICE,
                self.counts.refused,
                self.options.peer_timeout_s
            ),
        ))
    }

    /// Step, send, log.
    fn cycle(&mut self, input: &S::Input, t_rx: u64, k: u64) {
        if self.alloc_for_test {
            drop(std::hint::black_box(Box::new(k)));
        }
        let task = &mut self.task;
        let epoch = self.retune.epoch();
        let mut row = None;
        let mut compute_ns = 0;
        let sent = self.tx.send_with(|out| {
            let t0 = monotonic_ns();
            row = Some(task.step(input, out));
            out.header_mut().param_epoch = epoch;
            let t_done = monotonic_ns();
            compute_ns = t_done.saturating_sub(t0);
            out.stamp(t_rx, compute_ns, t_done);
        });
        let mut row = match row {
            Some(r) => r,
            None => {
                // No sample was loaned, so nothing was stepped: step anyway, so that the
                // stage's state (the observer's, say) still follows every input.
                self.scratch = S::Output::default();
                let t0 = monotonic_ns();
                let r = self.task.step(input, &mut self.scratch);
                compute_ns = monotonic_ns().saturating_sub(t0);
                r
            }
        };
        if let Err(e) = sent {
            self.send_failed(k, e);
        }
        self.compute.record(compute_ns);
        self.counts.cycles += 1;
        if let Some(log) = self.log.as_mut() {
            row.set_compute_ns(compute_ns);
            log.log(row, self.lockstep);
        }
        // The next stage ran as soon as this one rang (it has the higher priority on a
        // shared core, or a core of its own): the next cycle's loan costs nobody here.
        self.tx.prepare();
    }

    fn send_failed(&mut self, k: u64, e: SendError) {
        self.counts.send_failures += 1;
        if matches!(e, SendError::Notify(_)) {
            self.counts.notify_failures += 1;
        }
        if self.counts.send_failures == 1 {
            warn!(
                seq = k,
                "{}: {e} (counted in send_failures; the loop goes on)",
                S::Output::SERVICE
            );
        }
    }

    /// The peer watch (module docs), on a receive timeout.
    fn on_idle(&mut self) -> Option<Exit> {
        let now = Instant::now();
        if let Some(exit) = self.contract_exit(now) {
            return Some(exit);
        }
        let idle_s = now.duration_since(self.watch.last_input).as_secs_f64();
        let publishers = self.rx.publisher_count();
        match self
            .watch
            .judge(S::UPSTREAM, publishers, idle_s, self.options.peer_timeout_s)
        {
            Watch::Nothing => None,
            Watch::UpstreamLeft => Some(Exit::new(
                StopReason::UpstreamFinished,
                upstream_left(S::UPSTREAM),
            )),
            Watch::CheckDriver => self.check_driver(),
        }
    }

    fn check_driver(&mut self) -> Option<Exit> {
        let why = match driver_liveness(self.node.config()) {
            DriverLiveness::Alive => return None,
            DriverLiveness::Dead(who) => format!("driver {who} died"),
            DriverLiveness::Gone => "driver gone without a final sample".to_owned(),
        };
        match self.options.on_driver_loss {
            OnDriverLoss::Stop => {
                let detail = format!("{why}; stopping (--on-driver-loss stop)");
                warn!("{detail}");
                Some(Exit::new(StopReason::DriverLost, detail))
            }
            OnDriverLoss::Wait => {
                warn!("{why}; waiting for a driver (--on-driver-loss wait)");
                self.watch.waiting = true;
                None
            }
        }
    }

    /// Flushes the log, writes the summary, says how it ended.
    fn finish(
        mut self,
        exit: Exit,
        meter: &LoopMeter,
        allocs_per_loan: Option<f64>,
    ) -> StageOutcome {
        let mut failure = exit
            .is_failure()
            .then(|| format!("{}: {}", exit.reason, exit.detail));
        let log_dropped = match self.log.take() {
            Some(log) => {
                let dropped = log.dropped();
                log.finish().map(|s| s.dropped).unwrap_or_else(|e| {
                    failure.get_or_insert_with(|| e.to_string());
                    dropped
                })
            }
            None => 0,
        };
        let c = self.counts;
        let process = meter.finish_measured(c.cycles, self.tx.loans(), allocs_per_loan);
        let mut counters = self.task.counters();
        counters.insert("notify_failures".to_owned(), c.notify_failures);
        counters.insert(
            "param_unknown_epochs".to_owned(),
            self.retune.unknown_epochs(),
        );
        // After the meter: joining the thread and copying its records allocates.
        let records = self.params.finish_all();
        let summary = StageSummary {
            role: self.names.role.clone(),
            cycles: c.cycles,
            lost_samples: self.seq.lost,
            refused_inputs: c.refused,
            send_failures: c.send_failures,
            invalid_inputs: self.task.invalid_inputs(),
            compute_ns: self.compute.summary(),
            log_dropped,
            stop_reason: exit.reason,
            stop_detail: exit.detail.into_owned(),
            samples_without_wakeup: self.rx.unwoken(),
            counters,
            process,
            param_changes: records.applied,
            param_unapplied: records.unapplied,
            param_refused: records.refused,
        };
        if let Some(dir) = &self.log_dir {
            let path = dir.join(&self.names.summary);
            let written = serde_json::to_string_pretty(&summary)
                .map_err(std::io::Error::from)
                .and_then(|json| std::fs::write(&path, json));
            if let Err(e) = written {
                failure.get_or_insert_with(|| format!("writing {}: {e}", path.display()));
            }
        }
        info!(
            cycles = c.cycles,
            lost = self.seq.lost,
            refused = c.refused,
            send_failures = c.send_failures,
            "{} done: {} ({})",
            S::ROLE.as_str(),
            summary.stop_reason,
            summary.stop_detail
        );
        StageOutcome { summary, failure }
    }
}

/// `stop_detail` of [`StopReason::UpstreamFinished`].
const fn upstream_left(upstream: Role) -> &'static str {
    match upstream {
        Role::Estimator => "the estimator left after its last estimate",
        Role::Controller => "the controller left after its last command",
        Role::Driver => "the driver left",
        Role::Stage => "the stage upstream left after its last sample",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_are_lost_samples_and_a_sequence_going_back_is_a_new_driver() {
        let mut s = Sequence::default();
        assert!(!s.next(5, false), "a first sample is no restart");
        assert!(!s.next(6, false));
        assert!(!s.next(9, false));
        assert_eq!(s.lost, 2);
        assert!(!s.next(9, false), "a repeated sample is no restart");
        assert!(
            s.next(8, false),
            "any sample before the last one: a new driver"
        );
        assert!(!s.next(9, false));
        assert!(s.next(0, false), "back to 0: a new driver");
        assert!(!s.next(1, false));
        assert_eq!(s.lost, 2, "a restart loses nothing");
        assert!(s.next(40, true), "forced after a lost driver");
        assert!(!s.next(42, false));
        assert_eq!(s.lost, 3);
        assert!(!s.next(u64::MAX, false), "no overflow");
    }

    #[test]
    fn refusals_stop_only_when_none_is_accepted_for_the_timeout() {
        let t0 = Instant::now();
        let at = |ms| t0 + Duration::from_millis(ms);
        let e = ContractError::VersionMismatch {
            expected: 2,
            found: 99,
        };
        let mut r = Refusals::default();
        assert_eq!(r.persistent(at(10_000), 0.5), None, "nothing refused");
        r.refuse(e, at(0));
        r.refuse(e, at(400));
        assert_eq!(r.persistent(at(400), 0.5), None);
        r.accept();
        assert_eq!(
            r.persistent(at(900), 0.5),
            None,
            "a good sample ends a streak"
        );
        r.refuse(e, at(1000));
        assert_eq!(r.persistent(at(1500), 0.5), None);
        assert_eq!(r.persistent(at(1501), 0.5), Some(e));
    }

    #[test]
    fn the_peer_watch_waits_for_a_first_input_then_follows_its_upstream_and_the_driver() {
        let mut w = PeerWatch {
            seen: false,
            waiting: false,
            last_input: Instant::now(),
        };
        // Before the first input: nothing, whatever the peers do.
        assert_eq!(w.judge(Role::Estimator, 0, 10.0, 0.5), Watch::Nothing);
        assert_eq!(w.judge(Role::Driver, 0, 10.0, 0.5), Watch::Nothing);
        w.heard(Instant::now());
        assert_eq!(w.judge(Role::Driver, 1, 0.4, 0.5), Watch::Nothing);
        assert_eq!(w.judge(Role::Driver, 1, 0.6, 0.5), Watch::CheckDriver);
        // A driver's publisher leaving is judged by the driver check, not as an upstream.
        assert_eq!(w.judge(Role::Driver, 0, 0.1, 0.5), Watch::Nothing);
        // A feeding stage leaving stops at once; else the driver check as for the driver.
        assert_eq!(w.judge(Role::Estimator, 0, 0.1, 0.5), Watch::UpstreamLeft);
        assert_eq!(w.judge(Role::Estimator, 1, 0.6, 0.5), Watch::CheckDriver);
        // While waiting for a new driver: no more checks, but a leaving upstream still stops.
        w.waiting = true;
        assert_eq!(w.judge(Role::Driver, 1, 60.0, 0.5), Watch::Nothing);
        assert_eq!(w.judge(Role::Estimator, 1, 60.0, 0.5), Watch::Nothing);
        assert_eq!(w.judge(Role::Estimator, 0, 60.0, 0.5), Watch::UpstreamLeft);
    }

    #[test]
    fn contract_violations_and_receive_failures_are_the_failing_ends() {
        for (r, fails) in [
            (StopReason::DriverFinished, false),
            (StopReason::Signal, false),
            (StopReason::DriverLost, false),
            (StopReason::UpstreamFinished, false),
            (StopReason::ContractViolation, true),
            (StopReason::ReceiveFailed, true),
        ] {
            assert_eq!(Exit::new(r, "").is_failure(), fails, "{r}");
        }
    }

    #[test]
    fn outputs_are_stamped_with_the_three_times() {
        let mut e = StateEstimate::default();
        e.stamp(1, 2, 3);
        assert_eq!((e.t_receive_ns, e.compute_ns, e.t_publish_ns), (1, 2, 3));
        let mut c = TorqueCommand::default();
        c.stamp(4, 5, 6);
        assert_eq!((c.t_receive_ns, c.compute_ns, c.t_publish_ns), (4, 5, 6));
    }
}
