//! The arm on the bus: one process-data exchange per tick, the drives' state watched, units
//! scaled, and the driver's safe states mapped onto the drives' own.
//!
//! Tick k: [`read_sensors`](Driver::read_sensors) exchanges the process data once (the
//! outputs written at tick k - 1 go out, the inputs the drives latched come back), checks the
//! working counter, every device's AL state and every drive's CiA 402 state, and scales the
//! encoders; [`write_torques`](Driver::write_torques) puts tick k's torque into the outputs,
//! which the next exchange carries. That is EtherCAT's own rhythm: a frame carries the
//! previous cycle's outputs.
//!
//! Safe states: `zero_torque` is the drives' QUICK STOP (controlword 0x0002; the drive's quick
//! stop function removes torque, 0x605A); `hold_last` keeps OPERATION ENABLED with the last
//! torque. A bus the driver cannot reach (a lost frame, the link down) ends the run; the
//! drives' own process-data watchdog then removes their torque.

use std::time::{Duration, Instant};

use arm_cia402::pdo::{Inputs, Outputs};
use arm_cia402::scaling::Scaling;
use arm_cia402::state::{Enabler, Goal, State};
use arm_driver::{Driver, DriverError, Fault, SafeAction, SensorReading};
use ethercrab::SubDeviceState;

use crate::bus::{Bus, BusError};
use crate::startup::{Cyclic, DriveInfo};

/// How long an exchange outside the loop (start-up, before the first tick, shutdown) may take:
/// no tick waits for it, the drives' watchdog (100 ms by default) is what bounds it, and the
/// process may not be pinned or real-time yet.
const OUTSIDE_LOOP_TIMEOUT: Duration = Duration::from_millis(50);

/// One joint's drive.
pub struct Joint {
    /// Position on the bus.
    pub position: usize,
    /// Its units.
    pub scaling: Scaling,
    /// The drive's max torque [‰].
    pub max_permille: i16,
    enabler: Enabler,
    statusword: u16,
}

impl Joint {
    /// A joint's drive as start-up found it.
    pub fn new(info: &DriveInfo, scaling: Scaling) -> Self {
        Self {
            position: info.position,
            scaling,
            max_permille: info.max_torque_permille.min(i16::MAX as u16) as i16,
            enabler: Enabler::default(),
            statusword: 0,
        }
    }

    fn permille(&self, u_nm: f64) -> i16 {
        self.scaling
            .torque_permille(u_nm)
            .clamp(-self.max_permille, self.max_permille)
    }
}

/// The EtherCAT arm.
pub struct EthercatArm {
    bus: Bus,
    group: Cyclic,
    joints: Vec<Joint>,
    expected_wkc: u16,
    frame_timeout: Duration,
    /// Where the drives are led: SWITCHED ON before the loop, OPERATION ENABLED while it
    /// runs, the safe state's goal in it.
    goal: Goal,
    /// In the safe state.
    safe: bool,
    /// The tick the drives were last asked to enable (until all report OPERATION ENABLED).
    enabling_since: Option<u64>,
    /// Ticks a drive may take from the enable command to OPERATION ENABLED.
    enable_grace_ticks: u64,
    /// The last tick read.
    k: u64,
    /// Lockstep: the period [s] (the arm's time is the ticks').
    pub lockstep_dt: Option<f64>,
    started: Instant,
    dc_start_ns: Option<u64>,
    rtt: hdrhistogram::Histogram<u64>,
    exchanges: u64,
}

/// The outcome of one exchange.
struct Exchanged {
    wkc: u16,
    not_op: Option<(usize, SubDeviceState)>,
    dc_time_ns: Option<u64>,
}

impl EthercatArm {
    /// The arm on a group in OP.
    pub fn new(
        bus: Bus,
        group: Cyclic,
        joints: Vec<Joint>,
        frame_timeout: Duration,
        enable_grace_ticks: u64,
    ) -> Self {
        // Every drive has inputs and outputs: its read FMMU counts 1, its write FMMU 2.
        let expected_wkc = 3 * joints.len() as u16;
        Self {
            bus,
            group,
            joints,
            expected_wkc,
            frame_timeout,
            goal: Goal::SwitchedOn,
            safe: false,
            enabling_since: None,
            enable_grace_ticks,
            k: 0,
            lockstep_dt: None,
            started: Instant::now(),
            dc_start_ns: None,
            rtt: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("static histogram bounds are valid"),
            exchanges: 0,
        }
    }

    /// Whether the drives run on distributed clocks.
    pub fn dc(&self) -> bool {
        matches!(self.group, Cyclic::Dc(_))
    }

    /// One process-data exchange, checked: the named fault if the bus or a device says so.
    fn exchange(&mut self, timeout: Duration) -> Result<Exchanged, DriverError> {
        let md = self.bus.md;
        let t0 = Instant::now();
        let r = match &self.group {
            Cyclic::Sm(g) => self.bus.run(g.tx_rx(md), timeout).map(|r| {
                r.map(|r| Exchanged {
                    wkc: r.working_counter,
                    not_op: first_not_op(&r.subdevice_states),
                    dc_time_ns: None,
                })
            }),
            Cyclic::Dc(g) => self.bus.run(g.tx_rx_dc(md), timeout).map(|r| {
                r.map(|r| Exchanged {
                    wkc: r.working_counter,
                    not_op: first_not_op(&r.subdevice_states),
                    dc_time_ns: Some(r.extra.dc_system_time),
                })
            }),
        };
        let took = t0.elapsed();
        let e = match r {
            Ok(Ok(e)) => e,
            Ok(Err(e)) => {
                return Err(DriverError::named(
                    Fault::FieldbusFrameLost,
                    format!("process-data exchange failed: {e}"),
                ))
            }
            Err(BusError::Timeout { waited }) => {
                return Err(DriverError::named(
                    Fault::FieldbusFrameLost,
                    format!(
                        "no process-data frame back from the bus on {} within {waited:?} \
                         (frame timeout {timeout:?}; {} frames sent, {} received)",
                        self.bus.interface(),
                        self.bus.frames_sent,
                        self.bus.frames_received
                    ),
                ))
            }
            Err(e @ BusError::LinkDown { .. }) => {
                return Err(DriverError::named(Fault::FieldbusLinkDown, e.to_string()))
            }
            Err(e @ BusError::Io { .. }) => return Err(DriverError::fault("the bus's socket", e)),
        };
        self.exchanges += 1;
        let _ = self.rtt.record(took.as_nanos() as u64);
        Ok(e)
    }

    /// The tick's exchange and its checks.
    fn checked_exchange(&mut self, timeout: Duration) -> Result<Exchanged, DriverError> {
        let e = self.exchange(timeout)?;
        if e.wkc != self.expected_wkc {
            return Err(DriverError::named(
                Fault::FieldbusWorkingCounter,
                format!(
                    "process data came back with working counter {}, expected {} (a drive \
                     missing, not in OP, or not exchanging its process data)",
                    e.wkc, self.expected_wkc
                ),
            ));
        }
        if let Some((pos, state)) = e.not_op {
            return Err(DriverError::named(
                Fault::FieldbusStateLost,
                format!("the SubDevice at bus position {pos} left OP (now {state})"),
            ));
        }
        Ok(e)
    }

    /// Reads joint `i`'s inputs from the process image.
    fn inputs(&self, i: usize) -> Result<Inputs, DriverError> {
        let pos = self.joints[i].position;
        let decoded = self
            .group
            .subdevice(self.bus.md, pos)
            .map(|sd| Inputs::decode(sd.io_raw().inputs()));
        match decoded {
            Ok(Ok(i)) => Ok(i),
            Ok(Err(e)) => Err(DriverError::fault(format!("joint {i}'s inputs"), e)),
            Err(e) => Err(DriverError::message(format!("joint {i}'s drive: {e}"))),
        }
    }

    /// Writes joint `i`'s outputs into the process image.
    fn set_outputs(&self, i: usize, out: Outputs) -> Result<(), DriverError> {
        let pos = self.joints[i].position;
        let r = self
            .group
            .subdevice(self.bus.md, pos)
            .map(|sd| out.encode(sd.io_raw_mut().outputs()));
        match r {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(DriverError::fault(format!("joint {i}'s outputs"), e)),
            Err(e) => Err(DriverError::message(format!("joint {i}'s drive: {e}"))),
        }
    }

    /// Leads every drive towards `goal` (one controlword per exchange) until all are there
    /// or `limit` passed; one exchange per period, so drives on SYNC0 see each step.
    pub fn walk(
        &mut self,
        goal: Goal,
        period: Duration,
        limit: Duration,
    ) -> Result<(), DriverError> {
        let deadline = Instant::now() + limit;
        loop {
            let mut done = true;
            for i in 0..self.joints.len() {
                let sw = self.joints[i].statusword;
                let state = State::from_statusword(sw);
                done &= match goal {
                    Goal::Enabled => state == State::OperationEnabled,
                    Goal::SwitchedOn => state == State::SwitchedOn,
                    Goal::QuickStop => !state.torque_on(),
                };
                let cw = self.joints[i].enabler.controlword(sw, goal);
                self.set_outputs(
                    i,
                    Outputs {
                        controlword: cw,
                        target_torque: 0,
                    },
                )?;
            }
            if done && self.exchanges > 0 {
                return Ok(());
            }
            if Instant::now() > deadline {
                let states: Vec<String> = self
                    .joints
                    .iter()
                    .map(|j| State::from_statusword(j.statusword).to_string())
                    .collect();
                return Err(DriverError::named(
                    Fault::FieldbusDriveFault,
                    format!("the drives did not reach {goal:?} within {limit:?}: {states:?}"),
                ));
            }
            self.exchange_statuswords()?;
            std::thread::sleep(period);
        }
    }

    /// Best effort, once: the error code of joint `i`'s drive (0x603F), for the fault's text.
    fn error_code(&mut self, i: usize) -> Option<u16> {
        let pos = self.joints[i].position;
        let md = self.bus.md;
        let limit = Duration::from_millis(50);
        let sd = self.group.subdevice(md, pos).ok()?;
        let r = self
            .bus
            .run(sd.sdo_read::<u16>(arm_cia402::obj::ERROR_CODE, 0), limit);
        r.ok()?.ok()
    }
}

impl EthercatArm {
    /// The bus's counters and the process-data round trip's quantiles.
    pub fn bus_counters(&self) -> Vec<(&'static str, u64)> {
        let q = |p: f64| {
            if self.rtt.is_empty() {
                0
            } else {
                self.rtt.value_at_quantile(p)
            }
        };
        vec![
            ("pd_exchanges", self.exchanges),
            ("pd_round_trip_p50_ns", q(0.5)),
            ("pd_round_trip_p99_ns", q(0.99)),
            ("pd_round_trip_p9999_ns", q(0.9999)),
            ("pd_round_trip_max_ns", self.rtt.max()),
            ("frames_sent", self.bus.frames_sent),
            ("frames_received", self.bus.frames_received),
            ("frames_stray", self.bus.frames_stray),
            ("distributed_clocks", u64::from(self.dc())),
        ]
    }

    /// `n` exchanges one period apart with the drives held SWITCHED ON (no loop, no torque):
    /// the bus's round trip alone, for the benchmark. Starts the histogram afresh.
    pub fn round_trips(&mut self, n: u64, period: Duration) -> Result<(), DriverError> {
        self.rtt.reset();
        self.exchanges = 0;
        let start = Instant::now();
        for i in 0..n {
            let due = start + period * (i as u32 + 1);
            if let Some(d) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
            self.idle_exchange()?;
        }
        Ok(())
    }

    /// One exchange holding the drives where the goal is (before the loop: SWITCHED ON).
    fn idle_exchange(&mut self) -> Result<(), DriverError> {
        self.write_outputs(None)?;
        self.exchange_statuswords()
    }

    /// One exchange outside the loop, and every drive's statusword from it.
    fn exchange_statuswords(&mut self) -> Result<(), DriverError> {
        self.checked_exchange(OUTSIDE_LOOP_TIMEOUT)?;
        for i in 0..self.joints.len() {
            self.joints[i].statusword = self.inputs(i)?.statusword;
        }
        Ok(())
    }

    /// Every drive's outputs for the next exchange: the controlword that leads it to the goal,
    /// and `torque_nm` (zero without, and in a quick stop).
    fn write_outputs(&mut self, torque_nm: Option<&[f64]>) -> Result<(), DriverError> {
        for i in 0..self.joints.len() {
            let goal = self.goal;
            let j = &mut self.joints[i];
            let controlword = j.enabler.controlword(j.statusword, goal);
            let target_torque = match (goal, torque_nm) {
                (Goal::Enabled, Some(u)) => j.permille(u[i]),
                _ => 0,
            };
            self.set_outputs(
                i,
                Outputs {
                    controlword,
                    target_torque,
                },
            )?;
        }
        Ok(())
    }

    /// A drive's state against what the driver asked of it: a fault is `fieldbus_drive_fault`
    /// (with the drive's error code), and so is a drive out of OPERATION ENABLED while the loop
    /// runs, once the grace after an enable has passed.
    fn check_state(&mut self, i: usize, state: State) -> Result<(), DriverError> {
        let pos = self.joints[i].position;
        if matches!(state, State::Fault | State::FaultReactionActive) {
            let code = self
                .error_code(i)
                .map_or_else(|| "unread".to_owned(), |c| format!("{c:#06x}"));
            return Err(DriverError::named(
                Fault::FieldbusDriveFault,
                format!(
                    "joint {i}'s drive (bus position {pos}) reports {state}, error code {code}"
                ),
            ));
        }
        let enabling = self
            .enabling_since
            .is_some_and(|k0| self.k.saturating_sub(k0) < self.enable_grace_ticks);
        if self.goal == Goal::Enabled && state != State::OperationEnabled && !enabling {
            let what = if self.enabling_since.is_some() {
                format!(
                    "did not reach OPERATION ENABLED within {} ticks",
                    self.enable_grace_ticks
                )
            } else {
                "left OPERATION ENABLED".to_owned()
            };
            return Err(DriverError::named(
                Fault::FieldbusDriveFault,
                format!("joint {i}'s drive (bus position {pos}) {what}: {state}"),
            ));
        }
        Ok(())
    }
}

fn first_not_op(states: &[SubDeviceState]) -> Option<(usize, SubDeviceState)> {
    states
        .iter()
        .position(|s| *s != SubDeviceState::Op)
        .map(|i| (i, states[i]))
}

impl Driver for EthercatArm {
    fn name(&self) -> &'static str {
        "ethercat"
    }

    fn n_links(&self) -> usize {
        self.joints.len()
    }

    fn read_sensors(&mut self, k: u64, out: &mut SensorReading) -> Result<(), DriverError> {
        self.k = k;
        if k == 0 && !self.safe {
            // The loop starts: the drives are enabled by this tick's frame (SWITCHED ON to
            // OPERATION ENABLED is one controlword), with zero torque until the first command.
            self.goal = Goal::Enabled;
            self.enabling_since = Some(0);
            self.write_outputs(None)?;
        }
        let e = self.checked_exchange(self.frame_timeout)?;
        let mut all_enabled = true;
        for i in 0..self.joints.len() {
            let inp = self.inputs(i)?;
            self.joints[i].statusword = inp.statusword;
            let state = State::from_statusword(inp.statusword);
            self.check_state(i, state)?;
            all_enabled &= state == State::OperationEnabled;
            let s = &self.joints[i].scaling;
            out.link_pos_rad[i] = s.link_rad(inp.link_position);
            out.motor_pos_rad[i] = s.motor_rad(inp.position);
            out.motor_vel_rad_s[i] = s.motor_rad_s(inp.velocity);
            out.link_vel_rad_s[i] = 0.0;
        }
        if all_enabled {
            self.enabling_since = None;
        }
        // The arm's time since tick 0: the bus's (the DC reference clock) when it has one;
        // in lockstep the ticks' (the drives' cycle is the frame); else the host's.
        if k == 0 {
            self.started = Instant::now();
        }
        out.arm_time_s = match (e.dc_time_ns, self.lockstep_dt) {
            (_, Some(dt)) => k as f64 * dt,
            (Some(t), None) => {
                let t0 = *self.dc_start_ns.get_or_insert(t);
                t.saturating_sub(t0) as f64 * 1e-9
            }
            (None, None) => self.started.elapsed().as_secs_f64(),
        };
        out.has_truth = false;
        Ok(())
    }

    fn write_torques(&mut self, _k: u64, torque_nm: &[f64]) -> Result<(), DriverError> {
        self.write_outputs(Some(torque_nm))
    }

    fn accepted_torque(&self, commanded: &[f64], out: &mut [f64]) {
        for ((o, c), j) in out.iter_mut().zip(commanded).zip(&self.joints) {
            // A drive not (yet) in OPERATION ENABLED applies no torque.
            let enabled = State::from_statusword(j.statusword) == State::OperationEnabled;
            *o = if enabled && self.goal == Goal::Enabled {
                j.scaling.torque_nm(j.permille(*c))
            } else {
                0.0
            };
        }
    }

    fn enter_safe_state(&mut self, action: SafeAction) -> Result<(), DriverError> {
        self.safe = true;
        self.enabling_since = None;
        self.goal = match action {
            SafeAction::ZeroTorque => Goal::QuickStop,
            SafeAction::HoldLast => Goal::Enabled,
        };
        if self.goal == Goal::QuickStop {
            // The quick stop goes out now, not at the next tick: the loop may be ending.
            self.write_outputs(None)?;
            if let Err(e) = self.exchange(self.frame_timeout) {
                tracing::warn!(
                    "the quick stop could not be sent ({e}); the drives' process-data \
                     watchdog removes their torque"
                );
            }
        }
        Ok(())
    }

    fn leave_safe_state(&mut self) -> Result<(), DriverError> {
        // The drives walk back to OPERATION ENABLED over the next ticks (from QUICK STOP:
        // SWITCH ON DISABLED, READY, SWITCHED ON, ENABLED), applying torque once there.
        self.safe = false;
        self.goal = Goal::Enabled;
        self.enabling_since = Some(self.k);
        Ok(())
    }

    fn idle(&mut self) -> Result<(), DriverError> {
        // Before the loop: keep the drives' watchdog fed and hold them SWITCHED ON.
        self.idle_exchange()
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.bus_counters()
    }

    fn torque_step_nm(&self) -> Vec<f64> {
        self.joints
            .iter()
            .map(|j| j.scaling.torque_step_nm())
            .collect()
    }

    fn torque_peak_nm(&self) -> Vec<f64> {
        self.joints
            .iter()
            .map(|j| j.scaling.torque_nm(j.max_permille).abs())
            .collect()
    }

    fn shutdown(&mut self) -> Result<(), DriverError> {
        // Torque off through the drives' own state machine before the bus goes quiet.
        self.safe = true;
        self.goal = Goal::QuickStop;
        let r = self.walk(
            Goal::QuickStop,
            Duration::from_millis(1),
            Duration::from_millis(100),
        );
        if let Err(e) = r {
            tracing::warn!("shutting the drives down: {e}");
        }
        Ok(())
    }
}
