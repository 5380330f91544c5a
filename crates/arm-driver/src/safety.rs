//! [`Safety`]: whether the arm is in its safe state, and the record of every entry
//! (`safe_stop`, `safe_events` of `driver_summary.json`).

use arm_ipc::monotonic_ns;
use arm_schema::{Fault, SafeAction, SafeStop};
use tracing::{error, warn};

use crate::watchdog::Trip;
use crate::Driver;

/// Room for this many safe-state entries before the record allocates (entries are rare: a
/// run has one or two).
const EVENTS_RESERVED: usize = 8;

/// The safe-state episodes of a run.
#[derive(Debug)]
pub struct Safety {
    /// Every entry, in order.
    events: Vec<SafeStop>,
    /// Index in `events` of the episode the arm is in (`None`: not in the safe state).
    current: Option<usize>,
    action: SafeAction,
}

/// Why the safe state is entered.
#[derive(Debug)]
pub struct Entry {
    /// The fault.
    pub fault: Fault,
    /// The tick at which it is entered.
    pub cycle: u64,
    /// (tick, arrival ns) of the last applied command, if any.
    pub last_good: Option<(u64, u64)>,
    /// The watchdog's count, for a stale-command entry.
    pub trip: Option<Trip>,
    /// What happened, in words.
    pub detail: String,
}

impl Safety {
    /// No episode yet; entries will apply `action`.
    pub fn new(action: SafeAction) -> Self {
        Self {
            events: Vec::with_capacity(EVENTS_RESERVED),
            current: None,
            action,
        }
    }

    /// Whether the arm is in its safe state.
    pub fn is_safe(&self) -> bool {
        self.current.is_some()
    }

    /// What the safe state does.
    pub fn action(&self) -> SafeAction {
        self.action
    }

    /// The episode the arm is in, as an index for [`explain`](Self::explain).
    pub fn current(&self) -> Option<usize> {
        self.current
    }

    /// Enters the safe state now (tells the driver at once) unless already in it.
    pub fn enter(&mut self, driver: &mut impl Driver, e: Entry) {
        if self.is_safe() {
            return;
        }
        let now = monotonic_ns();
        let (last_cycle, t_last) = e.last_good.unwrap_or((0, now));
        let (time_to_safe_ns, host_stall_ns, stale_ticks) = match e.trip {
            Some(t) if e.fault.is_stale() => {
                (now.saturating_sub(t_last), t.host_stall_ns, t.stale_ticks)
            }
            _ if e.fault.is_stale() => (now.saturating_sub(t_last), 0, 0),
            _ => (0, 0, 0),
        };
        if let Err(err) = driver.enter_safe_state(self.action) {
            error!("the driver failed to enter its safe state: {err}");
        }
        warn!(
            fault = %e.fault,
            cycle = e.cycle,
            last_good_cycle = last_cycle,
            time_to_safe_us = time_to_safe_ns / 1000,
            host_stall_us = host_stall_ns / 1000,
            stale_ticks,
            action = ?self.action,
            "{} → safe state",
            e.detail
        );
        self.current = Some(self.events.len());
        self.events.push(SafeStop {
            fault: e.fault,
            cycle: e.cycle,
            last_good_cycle: last_cycle,
            time_to_safe_ns,
            host_stall_ns,
            stale_ticks,
            at_mono_ns: now,
            detail: e.detail,
        });
    }

    /// Leaves the safe state (a re-arm the driver accepted).
    pub fn leave(&mut self) {
        self.current = None;
    }

    /// Names the fault of `episode` once its cause is known (after the fact, so finding it
    /// out does not delay the safe state).
    pub fn explain(&mut self, episode: usize, fault: Fault, why: &str) {
        if let Some(stop) = self.events.get_mut(episode) {
            let detail = format!(
                "no fresh valid torque command for {} periods ({why})",
                stop.stale_ticks
            );
            warn!(%fault, "{detail}");
            stop.fault = fault;
            stop.detail = detail;
        }
    }

    /// The record, every entry in order, taken out (the arm stays as it is).
    pub fn take_events(&mut self) -> Vec<SafeStop> {
        std::mem::take(&mut self.events)
    }
}
