//! [`Loop`]: one tick of the driver, in the order the contract gives it: read the arm
//! (a reading that cannot be the arm's is a sensor fault, [`SensorCheck`]), publish sample k, wait for command k (until the deadline), pass it through the
//! [`CommandGate`], let the watchdog and the position limits decide the safe state, write
//! the torque, find out why commands went stale, hold the tick. What is left of the tick
//! (the driver's work between ticks, such as a simulated arm's integration, the
//! histograms, the log row, the next sample's loan) is done in the spin before the next
//! tick where it fits there, so that it replaces spinning instead of adding to the CPU.
//!
//! A tick allocates nothing (warnings and safe-state entries aside): the reading and the
//! command live on the stack, the log row in the loop, the histograms and the log queue are
//! sized at start.

use std::time::{Duration, Instant};

use crate::row::DriverRow;
use anyhow::anyhow;
use arm_ipc::{monotonic_ns, stop_requested, CsvLog, RecvError, RunMode, SampleRx, WakeMark};
use arm_schema::{Fault, SafeAction, StopReason};
use shared_types::{
    check_header, SampleHeader, SensorSample, TorqueCommand, MAX_LINKS, NO_COMMAND_SEQ,
};
use tracing::warn;

use crate::clock::TickClock;
use crate::gate::{Admission, CommandGate};
use crate::guard::ExitGuard;
use crate::peers::PeerWatch;
use crate::phase::TickPhase;
use crate::recorder::{Go, RecorderWait};
use crate::sensor::SensorCheck;
use crate::summary::{Counters, Latencies};
use crate::{ArmTime, Clock, Driver, DriverError, SensorReading};

/// How far past its timeout a wait may return before the difference counts as time the host
/// did not run the process (wake-up latency on this machine class is far below this).
const HOST_STALL_SLACK: Duration = Duration::from_micros(300);

/// On a shared tick grid, how long before the grid's start tick 0 runs \[ns\]: time for
/// the stages' first step (cold caches, first page touches), less than their peer timeout.
const GRID_TICK0_LEAD_NS: u64 = 250_000_000;

/// How the loop ended.
pub struct End {
    /// Why.
    pub reason: StopReason,
    /// The error that ended it (a driver fault).
    pub error: Option<anyhow::Error>,
}

impl End {
    fn stop(reason: StopReason) -> Self {
        Self {
            reason,
            error: None,
        }
    }

    fn fault(e: anyhow::Error) -> Self {
        Self {
            reason: StopReason::DriverFault,
            error: Some(e),
        }
    }

    /// Every cycle ran, or a signal stopped the run: nothing went wrong.
    pub fn is_clean(&self) -> bool {
        matches!(self.reason, StopReason::Completed | StopReason::Signal)
    }
}

/// What the loop runs with (fixed for the run).
pub struct Setup {
    pub n: usize,
    pub mode: RunMode,
    pub clock: Clock,
    pub arm_time: ArmTime,
    /// Tick 0 (and, in lockstep, every tick) waits this long for its command.
    pub stall: Duration,
    pub stall_timeout_s: f64,
    /// The contract version stamped on samples (a test hook may change it).
    pub wire_version: u32,
    pub gate: CommandGate,
    pub position_limit: [f64; MAX_LINKS],
    /// The plausibility check of the readings (`sensor_invalid`).
    pub sensor: SensorCheck,
    /// Ring the estimator's doorbell when the spin to the next tick starts
    /// (`DriverArgs::wake_ahead`).
    pub wake_ahead: bool,
    /// The shared tick grid's epoch (`DriverArgs::epoch_ns`).
    pub epoch_ns: Option<u64>,
    /// Test hook: allocate once per tick (`--alloc-per-cycle-for-test`).
    pub alloc_per_tick_for_test: bool,
}

/// The tick being run.
struct Tick {
    k: u64,
    t_read: Instant,
    t_pub: u64,
    /// When the tick began: on the host's schedule, or where the hardware's tick fell.
    start: Instant,
    /// The host did not run the driver in time for this tick (excuses its miss).
    host_late: bool,
    /// The arm is simulated in this process on the host clock (host stalls move the schedule).
    sim_clock: bool,
    /// Commands signalled after this mark answer this tick's sample.
    mark: Option<WakeMark>,
    /// The tick itself started over a quarter period late (the row's `FLAG_HOST_LATE`).
    started_late: bool,
    /// How late it started [ns], where that is measured (realtime, after tick 0).
    late_ns: Option<u64>,
    /// The hop latencies of the command that answered it [ns].
    hops: Option<[u64; 4]>,
}

/// When the wait for the tick's command gives up, and from when it polls instead of sleeping.
struct Window {
    deadline: Instant,
    spin_from: Instant,
}

/// The driver loop's state apart from what the [`ExitGuard`] holds.
pub struct Loop<'p> {
    pub set: Setup,
    pub cmd_rx: &'p mut SampleRx<TorqueCommand>,
    pub clock: TickClock,
    pub phase: TickPhase,
    pub peers: PeerWatch,
    pub log: Option<CsvLog<DriverRow>>,
    pub lat: Latencies,
    pub counters: Counters,
    pub reading: SensorReading,
    /// Lockstep with a recorder: its progress, which each tick waits for.
    pub recorder: Option<RecorderWait>,
    /// The torque in force, and the command it came from.
    u_applied: [f64; MAX_LINKS],
    applied_seq: u64,
    /// What the arm took of `u_applied` ([`Driver::accepted_torque`]): reported in the sample.
    u_accepted: [f64; MAX_LINKS],
    /// Peak duration of [`Self::settle`], decaying: whether it fits in the spin.
    settle_cost: Duration,
    /// On the shared tick grid: how many periods behind its numbering the ticks run.
    grid_late: Option<u64>,
    /// The tick's log row. Cleared after it is logged and filled from the reading once the
    /// command is in, so that neither is between sample k's publish and command k.
    row: DriverRow,
}

impl<'p> Loop<'p> {
    /// A loop that has applied nothing yet.
    pub fn new(
        set: Setup,
        cmd_rx: &'p mut SampleRx<TorqueCommand>,
        clock: TickClock,
        peers: PeerWatch,
        log: Option<CsvLog<DriverRow>>,
        lat: Latencies,
    ) -> Self {
        let phase = TickPhase::new(clock.period());
        let set_n = set.n;
        Self {
            set,
            cmd_rx,
            clock,
            phase,
            peers,
            log,
            lat,
            counters: Counters::default(),
            reading: SensorReading::default(),
            recorder: None,
            u_applied: [0.0; MAX_LINKS],
            applied_seq: NO_COMMAND_SEQ,
            u_accepted: [0.0; MAX_LINKS],
            settle_cost: Duration::ZERO,
            grid_late: None,
            row: DriverRow::zeroed(set_n),
        }
    }

    /// Runs ticks `0..cycles` until the last, a signal or a fault.
    pub fn run<D: Driver>(&mut self, g: &mut ExitGuard<'_, D>, cycles: u64) -> End {
        for k in 0..cycles {
            if let Err(end) = self.tick(g, k) {
                return end;
            }
        }
        End::stop(StopReason::Completed)
    }

    /// Where `ticks` ticks fell on the shared grid (`None` without one, or before tick 1).
    pub fn tick_grid(&self, ticks: u64) -> Option<arm_schema::TickGrid> {
        let (epoch_ns, late) = (self.set.epoch_ns?, self.grid_late?);
        let last = ticks.checked_sub(1)?;
        Some(arm_schema::TickGrid {
            epoch_ns,
            period_ns: self.clock.period_ns(),
            late_start_periods: late,
            end_offset_ns: self.clock.grid_offset_ns(epoch_ns, late, last),
        })
    }

    fn realtime(&self) -> bool {
        self.set.mode == RunMode::Realtime
    }

    fn period(&self) -> Duration {
        self.clock.period()
    }

    /// Tick `k`; `Err` ends the loop.
    fn tick<D: Driver>(&mut self, g: &mut ExitGuard<'_, D>, k: u64) -> Result<(), End> {
        if let Some(w) = &mut self.recorder {
            if w.before(k, self.set.stall) == Go::Stop {
                return Err(End::stop(StopReason::Signal));
            }
        }
        if self.realtime() && self.set.clock == Clock::Host && k > 0 {
            // Before the command wait, whose end is this timer's instant (`clock` docs). The
            // previous tick armed it already unless the schedule moved since.
            self.clock.arm(k);
        }
        if k == 0 && self.realtime() && self.set.clock == Clock::Host {
            if let Some(e) = self.set.epoch_ns {
                // On a shared grid, tick 0 waits until shortly before the grid's first
                // period: the stages then idle from their first sample to the grid's start
                // for less than their peer timeout, instead of looking for the driver's
                // liveness (a scan of every domain's files) when the first ticks are due.
                let at = arm_ipc::instant_at_monotonic(e.saturating_sub(GRID_TICK0_LEAD_NS));
                std::thread::sleep(at.saturating_duration_since(Instant::now()));
            }
        }
        let mut t = self.read(g, k)?;
        if self.set.alloc_per_tick_for_test {
            drop(std::hint::black_box(Box::new(k)));
        }
        self.publish(g, &mut t);
        let stop = match self.wait_command(g, &mut t)? {
            Some((c, t_rx)) => {
                self.apply(g, &mut t, &c, t_rx);
                None
            }
            None => self.no_command(g, &mut t),
        };
        self.check_arm(g, &mut t);
        self.write(g, &mut t)?;
        if let Some((episode, fault, why)) = self.peers.poll(k, g.safety.is_safe()) {
            g.safety.explain(episode, fault, &why);
        }
        if let Some(reason) = stop {
            // A stalled lockstep run or a missing first command ends the run (safe state).
            self.settle(g, &t)?;
            return Err(End::stop(reason));
        }
        if self.realtime() && self.set.clock == Clock::Host {
            if k == 0 {
                match self.set.epoch_ns {
                    Some(e) => self.grid_late = Some(self.clock.start_on_grid(e)),
                    None => self.clock.start_at(Instant::now()),
                }
            }
            // The loop spins through the last `tick_spin` before the next tick (the timer's
            // wake-up margin): the rest of this tick done there takes the spin's place
            // instead of adding to the CPU. Only if it has fit with room to spare, so the
            // next tick does not start late for it.
            let in_spin = self.settle_cost * 2 < self.clock.spin();
            if !in_spin {
                self.settle(g, &t)?;
            }
            let next = self.clock.sleep_to_spin(k);
            if self.set.wake_ahead {
                g.tx.wake_ahead();
            }
            if in_spin {
                self.settle(g, &t)?;
            }
            TickClock::spin_until(next);
        } else {
            self.settle(g, &t)?;
        }
        if stop_requested() {
            return Err(End::stop(StopReason::Signal));
        }
        Ok(())
    }

    /// Reads the arm and times the tick.
    fn read<D: Driver>(&mut self, g: &mut ExitGuard<'_, D>, k: u64) -> Result<Tick, End> {
        g.driver
            .read_sensors(k, &mut self.reading)
            .map_err(|e| driver_fault(g, k, "reading sensors", e))?;
        let (t_read, t_pub) = (Instant::now(), monotonic_ns());
        self.check_reading(g, k, t_read);
        let (rt, host) = (self.realtime(), self.set.clock == Clock::Host);
        // Tick 0's reading waits for the first command, so the hardware's phase starts at 1.
        let start = match (rt, host) {
            (true, true) => self.clock.at(k),
            (true, false) if k > 0 => self.phase.observe(t_read),
            _ => t_read,
        };
        // How late this tick started; a tick the host did not run in time excuses its miss.
        let late = t_read.saturating_duration_since(start);
        let measured = rt && k > 0;
        let host_late = measured && late > self.period() / 4;
        // A simulated arm keeps its time in the driver's ticks: time the machine did not run
        // this process is not the arm's, so it moves the schedule (and this tick's deadline)
        // instead of eating the peers' period; the peers on its core lost that time too.
        // Bounded by the clock's re-anchoring, which takes over past a whole period.
        // On a grid several arms share, the grid is the arms' common time (as a hardware
        // clock is): a stall is not excused, the late tick keeps its deadline, and a miss it
        // causes is the host's (`host_late`).
        let sim_clock = rt
            && host
            && self.set.arm_time == ArmTime::DriverTicks
            && k > 0
            && !self.clock.on_grid();
        if sim_clock && late > HOST_STALL_SLACK {
            self.clock.excuse(late);
        }
        Ok(Tick {
            k,
            t_read,
            t_pub,
            start,
            host_late,
            sim_clock,
            mark: None,
            started_late: host_late,
            late_ns: measured.then_some(late.as_nanos() as u64),
            hops: None,
        })
    }

    /// A reading that cannot be the arm's (non-finite, or a jump beyond the speed limit) is a
    /// sensor fault: the safe state at once, before the sample goes out (it is published as
    /// read, flagged safe, so the peers see what happened). Every such reading is counted.
    fn check_reading<D: Driver>(&mut self, g: &mut ExitGuard<'_, D>, k: u64, at: Instant) {
        let Some(bad) = self.set.sensor.check(k, &self.reading, at) else {
            return;
        };
        let c = &mut self.counters;
        c.invalid_readings += 1;
        if !g.safety.is_safe() {
            // Safety::enter logs the detail.
            g.enter(Fault::SensorInvalid, k, None, bad.to_string());
        } else if c.invalid_readings <= 5 || c.invalid_readings.is_multiple_of(1000) {
            warn!(
                seq = k,
                invalid = c.invalid_readings,
                "{bad}; in the safe state"
            );
        }
    }

    /// Publishes sample k. A failed loan or send is counted and the tick goes on: the
    /// watchdog decides what a missing answer means.
    fn publish<D: Driver>(&mut self, g: &mut ExitGuard<'_, D>, t: &mut Tick) {
        let (n, k, r) = (self.set.n, t.k, &self.reading);
        let (u, applied_seq, wire) = (&self.u_accepted, self.applied_seq, self.set.wire_version);
        let in_safe = g.safety.is_safe();
        // Command k is sent after sample k, so it rings after this mark: the first wait
        // sleeps at once instead of polling an empty queue first.
        t.mark = Some(self.cmd_rx.mark());
        let sent = g.tx.send_with(|smp| {
            smp.header = SampleHeader::new(n as u32, k);
            smp.header.contract_version = wire;
            smp.header
                .set(SensorSample::FLAG_HAS_TRUE_STATE, r.has_truth);
            smp.header.set(SensorSample::FLAG_SAFE_STATE, in_safe);
            smp.sim_time_s = r.arm_time_s;
            smp.t_publish_ns = t.t_pub;
            smp.link_pos_rad[..n].copy_from_slice(&r.link_pos_rad[..n]);
            smp.motor_pos_rad[..n].copy_from_slice(&r.motor_pos_rad[..n]);
            smp.link_vel_rad_s[..n].copy_from_slice(&r.link_vel_rad_s[..n]);
            smp.motor_vel_rad_s[..n].copy_from_slice(&r.motor_vel_rad_s[..n]);
            smp.applied_torque_nm[..n].copy_from_slice(&u[..n]);
            smp.applied_cmd_seq = applied_seq;
            smp.f_link_nm[..n].copy_from_slice(&r.f_link_nm[..n]);
            smp.f_motor_nm[..n].copy_from_slice(&r.f_motor_nm[..n]);
        });
        if let Err(e) = sent {
            let c = &mut self.counters;
            c.send_failures += 1;
            if c.send_failures <= 5 || c.send_failures.is_multiple_of(1000) {
                warn!(
                    seq = k,
                    failures = c.send_failures,
                    "sensor sample: {e}; going on"
                );
            }
        }
    }

    /// The wait for the command answering sample k.
    fn window(&mut self, t: &mut Tick) -> Window {
        let (k, p) = (t.k, self.period());
        let host = self.set.clock == Clock::Host;
        let deadline = match self.set.mode {
            RunMode::Realtime if k == 0 => t.t_read + self.set.stall,
            RunMode::Realtime if host => self.clock.at(k + 1),
            // The hardware's next sample ends the tick: stop waiting a little before it, so
            // the next read is not already late. Anchored to the hardware's tick, not to
            // this read, so wake-up latency does not accumulate (see `phase`).
            RunMode::Realtime => t.start + p - p / 10,
            RunMode::Lockstep => t.t_read + self.set.stall,
        };
        // Host clock: the last `tick_spin` before the next tick is polled, not slept through,
        // so that a tick without a command (the safe state, a miss) still starts on time. A
        // blocking wait up to the tick itself would start it late by the wake-up latency,
        // failing the checker's rate clause.
        let spin_from = if self.realtime() && host && k > 0 {
            self.clock.wake_after(k)
        } else {
            deadline
        };
        let mut w = Window {
            deadline,
            spin_from,
        };
        if t.sim_clock {
            // From the tick's read to here the driver only computes.
            let stolen = Instant::now().saturating_duration_since(t.t_read + HOST_STALL_SLACK);
            if !stolen.is_zero() {
                t.host_late |= stolen > p / 4;
                self.excuse(stolen, &mut w);
            }
        }
        w
    }

    /// Moves the schedule and the wait by `stolen` (see [`TickClock::excuse`]).
    fn excuse(&mut self, stolen: Duration, w: &mut Window) {
        self.clock.excuse(stolen);
        w.deadline += stolen;
        w.spin_from += stolen;
    }

    /// Waits for command k: `Ok(None)` if the deadline passed without it.
    fn wait_command<D: Driver>(
        &mut self,
        g: &mut ExitGuard<'_, D>,
        t: &mut Tick,
    ) -> Result<Option<(TorqueCommand, u64)>, End> {
        let mut w = self.window(t);
        let k = t.k;
        loop {
            let Some(got) = self.look(t, &mut w) else {
                return Ok(None);
            };
            match got {
                Ok(Some(c)) => {
                    let t_rx = monotonic_ns();
                    if let Err(e) = check_header(&c.header, self.set.n) {
                        let detail = format!("refusing torque commands: {e}");
                        g.enter(Fault::DriverFault, k, None, detail.clone());
                        return Err(End::fault(anyhow!(detail)));
                    }
                    match c.header.seq.cmp(&k) {
                        std::cmp::Ordering::Equal => return Ok(Some((c, t_rx))),
                        std::cmp::Ordering::Less => self.counters.late_commands += 1,
                        std::cmp::Ordering::Greater => {
                            warn!(seq = c.header.seq, k, "command from the future ignored");
                        }
                    }
                }
                Ok(None) => {}
                Err(RecvError::Stop) => return Err(End::stop(StopReason::Signal)),
                Err(e) => {
                    let e = anyhow::Error::new(e).context("receiving torque commands");
                    g.enter(Fault::DriverFault, k, None, format!("{e:#}"));
                    return Err(End::fault(e));
                }
            }
        }
    }

    /// One look for a command; `None` once the deadline has passed with nothing there.
    fn look(
        &mut self,
        t: &mut Tick,
        w: &mut Window,
    ) -> Option<Result<Option<TorqueCommand>, RecvError>> {
        let now = Instant::now();
        if now >= w.deadline {
            // The last look before the tick is given up: a command that arrived while this
            // process was not running (the host paused it, or its wake-up came late) is on
            // time for the arm, which has not moved on yet either.
            return match self.cmd_rx.try_recv() {
                Ok(None) => None,
                got => Some(got),
            };
        }
        if now >= w.spin_from {
            let got = self.cmd_rx.try_recv();
            if matches!(got, Ok(None)) {
                std::thread::yield_now();
            }
            return Some(got);
        }
        // Until the tick timer's instant, not before it (`clock` docs).
        let until = self.clock.wait_deadline(w.spin_from);
        let got = match t.mark.take() {
            Some(m) => self.cmd_rx.recv_since_until(m, until),
            None => self.cmd_rx.recv(until - now),
        };
        // Returning well after `spin_from` means the host did not run this process (on a
        // shared core the estimator and controller lost that time too): a miss on this tick
        // is the host's.
        let stolen = Instant::now().saturating_duration_since(w.spin_from + HOST_STALL_SLACK);
        t.host_late |= stolen > self.period() / 4;
        if t.sim_clock && !stolen.is_zero() {
            self.excuse(stolen, w);
        }
        Some(got)
    }

    /// Command k arrived in time: note its latencies and let the gate decide.
    fn apply<D: Driver>(
        &mut self,
        g: &mut ExitGuard<'_, D>,
        t: &mut Tick,
        c: &TorqueCommand,
        t_rx: u64,
    ) {
        let l = [
            c.t_est_receive_ns.saturating_sub(c.t_sensor_publish_ns),
            c.t_receive_ns.saturating_sub(c.t_est_publish_ns),
            t_rx.saturating_sub(c.t_publish_ns),
            t_rx.saturating_sub(c.t_sensor_publish_ns),
        ];
        // Into the histograms after the torque is written ([`Self::settle`]).
        t.hops = Some(l);
        self.row.latency_ns = l;
        self.row.ctl_compute_ns = c.compute_ns;
        let s = &mut self.counters;
        match self.set.gate.admit(c, t.k, &mut g.safety, g.driver) {
            Admission::Flagged => {
                // No command: the previous torque is held and the watchdog is not fed.
                s.flagged_commands += 1;
                self.row.flags |= DriverRow::FLAG_REJECTED;
                if s.flagged_commands <= 5 || s.flagged_commands.is_multiple_of(1000) {
                    warn!(
                        seq = t.k,
                        flagged = s.flagged_commands,
                        "torque command flagged invalid input by the controller: not applied"
                    );
                }
            }
            Admission::Rejected { finite, over_limit } => {
                s.rejected_commands += 1;
                self.row.flags |= DriverRow::FLAG_REJECTED;
                if s.rejected_commands <= 5 || s.rejected_commands.is_multiple_of(1000) {
                    warn!(
                        seq = t.k,
                        finite,
                        over_limit,
                        rejected = s.rejected_commands,
                        "torque command rejected (non-finite or beyond the limit); previous torque held"
                    );
                }
            }
            Admission::Ignored => s.ignored_in_safe_state += 1,
            Admission::Apply {
                torque,
                clamped,
                rearmed,
            } => {
                if rearmed {
                    s.rearms += 1;
                    self.row.flags |= DriverRow::FLAG_REARMED;
                }
                self.u_applied = torque;
                if clamped {
                    s.clamped_commands += 1;
                    self.row.flags |= DriverRow::FLAG_REJECTED;
                }
                self.applied_seq = t.k;
                g.watchdog.fed(t.k, t_rx);
            }
        }
    }

    /// No command k by the deadline: a miss (previous torque held), or, for tick 0 and in
    /// lockstep, the end of the run in the safe state.
    fn no_command<D: Driver>(
        &mut self,
        g: &mut ExitGuard<'_, D>,
        t: &mut Tick,
    ) -> Option<StopReason> {
        let k = t.k;
        if self.set.mode == RunMode::Lockstep || k == 0 {
            let (fault, reason, what) = if self.realtime() {
                (
                    Fault::NoFirstCommand,
                    StopReason::NoFirstCommand,
                    "no first command",
                )
            } else {
                (Fault::CommandStall, StopReason::CommandStall, "no command")
            };
            let detail = format!(
                "{what} for sample {k} within {} s",
                self.set.stall_timeout_s
            );
            g.enter(fault, k, None, detail);
            return Some(reason);
        }
        // (In the safe state no command is expected: not a miss.)
        if !g.safety.is_safe() {
            self.counters.deadline_misses += 1;
            if t.host_late {
                self.counters.deadline_misses_host += 1;
            }
            self.row.flags |= DriverRow::FLAG_DEADLINE_MISS;
        }
        None
    }

    /// The watchdog and the position limits; in the safe state, the safe torque.
    fn check_arm<D: Driver>(&mut self, g: &mut ExitGuard<'_, D>, t: &mut Tick) {
        let (k, n) = (t.k, self.set.n);
        let applied = self.applied_seq == k;
        // In lockstep every tick has its command (or the run stops), so the count is of
        // commands that came but were not applied (flagged or rejected): ticks, not time.
        if k > 0 && !applied && !g.safety.is_safe() {
            // Safe first, then find out why (listing the nodes takes milliseconds).
            let trip = match self.set.mode {
                RunMode::Realtime => g.watchdog.check(k, t.t_pub, monotonic_ns()),
                RunMode::Lockstep => g.watchdog.check_ticks(k),
            };
            if let Some(trip) = trip {
                let detail = format!(
                    "no fresh valid torque command for {} periods",
                    trip.stale_ticks
                );
                g.enter(Fault::StaleCommand, k, Some(trip), detail);
                if let Some(episode) = g.safety.current() {
                    self.peers.ask(k, episode);
                }
            }
        }
        if !g.safety.is_safe() {
            let q = &self.reading.link_pos_rad;
            let lim = &self.set.position_limit;
            // A NaN is beyond the limit too.
            if let Some(i) = (0..n).find(|&i| q[i].is_nan() || q[i].abs() > lim[i]) {
                let detail = format!("link {} at {:.4} rad beyond ±{} rad", i + 1, q[i], lim[i]);
                g.enter(Fault::PositionLimit, k, None, detail);
            }
        }
        if g.safety.is_safe() {
            self.row.flags |= DriverRow::FLAG_SAFE_STATE;
            self.applied_seq = NO_COMMAND_SEQ;
            if g.safety.action() == SafeAction::ZeroTorque {
                self.u_applied = [0.0; MAX_LINKS];
            }
        }
    }

    /// Writes the torque in force; the tick is done.
    fn write<D: Driver>(&mut self, g: &mut ExitGuard<'_, D>, t: &mut Tick) -> Result<(), End> {
        let (k, n) = (t.k, self.set.n);
        g.driver
            .write_torques(k, &self.u_applied[..n])
            .map_err(|e| driver_fault(g, k, "writing torques", e))?;
        g.driver
            .accepted_torque(&self.u_applied[..n], &mut self.u_accepted[..n]);
        g.cycles = k + 1;
        Ok(())
    }

    /// The rest of tick `k` once its torque is written: the driver's own work between ticks
    /// (a simulated arm's integration), the histograms, the log row and the next sample's
    /// loan. None of it is on the way from a sample to its torque; where it fits, the loop
    /// does it in the spin before the next tick ([`Self::tick`]).
    fn settle<D: Driver>(&mut self, g: &mut ExitGuard<'_, D>, t: &Tick) -> Result<(), End> {
        let (k, n) = (t.k, self.set.n);
        let t0 = Instant::now();
        g.driver
            .between_ticks(k)
            .map_err(|e| driver_fault(g, k, "between ticks", e))?;
        if let Some(late) = t.late_ns {
            self.lat.tick_late.record(late);
        }
        match t.hops {
            Some(_) if k == 0 && self.realtime() => self.lat.first_tick = true,
            Some(l) => {
                for (r, v) in self.lat.hops.iter_mut().zip(l) {
                    r.record(v);
                }
            }
            None => {}
        }
        if let Some(l) = self.log.as_mut() {
            let (r, row) = (&self.reading, &mut self.row);
            row.seq = k;
            row.t = r.arm_time_s;
            row.x[..n].copy_from_slice(&r.link_pos_rad[..n]);
            row.x[n..2 * n].copy_from_slice(&r.motor_pos_rad[..n]);
            row.x[2 * n..3 * n].copy_from_slice(&r.link_vel_rad_s[..n]);
            row.x[3 * n..4 * n].copy_from_slice(&r.motor_vel_rad_s[..n]);
            row.f[..n].copy_from_slice(&r.f_link_nm[..n]);
            row.f[n..2 * n].copy_from_slice(&r.f_motor_nm[..n]);
            if t.started_late {
                row.flags |= DriverRow::FLAG_HOST_LATE;
            }
            row.u[..n].copy_from_slice(&self.u_applied[..n]);
            row.cmd_seq = self.applied_seq;
            l.log(*row, self.set.mode == RunMode::Lockstep);
        }
        self.row = DriverRow::zeroed(n);
        // The next sample's loan and initialisation, so that its publish is only the copy
        // and the send.
        g.tx.prepare();
        // A peak that decays by 1/64 per tick: one host stall inside does not keep the
        // work out of the spin for long.
        let took = t0.elapsed();
        self.settle_cost = took.max(self.settle_cost - self.settle_cost / 64);
        Ok(())
    }
}

/// The driver's own `what` failed at tick `k`: the safe state now, and the loop ends with
/// the error (its chain in the safe stop's detail too).
fn driver_fault<D: Driver>(g: &mut ExitGuard<'_, D>, k: u64, what: &str, e: DriverError) -> End {
    let fault = e.fault_kind();
    let e = anyhow::Error::new(e);
    g.enter(fault, k, None, format!("{what}: {e:#}"));
    End::fault(e.context(format!("{what} at tick {k}")))
}
