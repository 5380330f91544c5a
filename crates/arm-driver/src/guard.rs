//! [`ExitGuard`]: what happens whichever way the driver loop ends. It holds the driver, the
//! sensor publisher and the arm's safety state for the loop, and when it is closed or
//! dropped (the loop's last tick, a signal, an error returned with `?`, a panic unwinding):
//!
//! 1. unless the run finished cleanly (all cycles, or a signal), it puts the arm in its safe
//!    state, once (the driver's `enter_safe_state`), if the loop has not already;
//! 2. it publishes the final sample, `FLAG_STOPPING` (and `FLAG_SAFE_STATE` if the arm is in
//!    its safe state), so estimator and controller stop;
//! 3. it calls [`Driver::shutdown`].

use arm_ipc::{monotonic_ns, SampleTx, SendError};
use arm_schema::Fault;
use shared_types::{SampleHeader, SensorSample};
use tracing::warn;

use crate::safety::{Entry, Safety};
use crate::watchdog::{Trip, Watchdog};
use crate::Driver;

/// The driver and its safety state for the length of the loop; see the module docs.
pub struct ExitGuard<'a, D: Driver> {
    /// The arm.
    pub driver: &'a mut D,
    /// `arm/sensor`.
    pub tx: &'a mut SampleTx<SensorSample>,
    /// Safe-state episodes.
    pub safety: Safety,
    /// The stale-command watchdog (and the last applied command).
    pub watchdog: Watchdog,
    n: usize,
    /// Ticks completed: the `seq` of the final sample.
    pub cycles: u64,
    clean: bool,
    closed: bool,
}

impl<'a, D: Driver> ExitGuard<'a, D> {
    /// Guards the loop of `driver` (with `n` links) publishing on `tx`.
    pub fn new(
        driver: &'a mut D,
        tx: &'a mut SampleTx<SensorSample>,
        safety: Safety,
        watchdog: Watchdog,
        n: usize,
    ) -> Self {
        Self {
            driver,
            tx,
            safety,
            watchdog,
            n,
            cycles: 0,
            clean: false,
            closed: false,
        }
    }

    /// Enters the safe state at tick `k` for `fault` (no-op if already in it).
    pub fn enter(&mut self, fault: Fault, k: u64, trip: Option<Trip>, detail: String) {
        let last_good = self.watchdog.last_good();
        self.safety.enter(
            self.driver,
            Entry {
                fault,
                cycle: k,
                last_good,
                trip,
                detail,
            },
        );
    }

    /// The loop ended cleanly (every cycle ran, or a signal stopped it): closing leaves the
    /// arm as the loop left it.
    pub fn finished_cleanly(&mut self) {
        self.clean = true;
    }

    /// Safe state (unless finished cleanly), final sample, shutdown; once (later calls do
    /// nothing). Returns how sending the final sample went (logged already).
    pub fn close(&mut self) -> Result<(), SendError> {
        if self.closed {
            return Ok(());
        }
        self.closed = true;
        if !self.clean {
            let why = if std::thread::panicking() {
                "the driver loop panicked"
            } else {
                "the driver loop ended without finishing its run"
            };
            self.enter(Fault::DriverFault, self.cycles, None, why.to_owned());
        }
        let (n, last, safe) = (self.n as u32, self.cycles, self.safety.is_safe());
        let sent = self.tx.send_with(|smp| {
            smp.header = SampleHeader::new(n, last);
            smp.header.set(SensorSample::FLAG_STOPPING, true);
            smp.header.set(SensorSample::FLAG_SAFE_STATE, safe);
            smp.t_publish_ns = monotonic_ns();
        });
        if let Err(e) = &sent {
            warn!("final sample (FLAG_STOPPING): {e}");
        }
        if let Err(e) = self.driver.shutdown() {
            warn!("driver shutdown: {e}");
        }
        sent
    }
}

impl<D: Driver> Drop for ExitGuard<'_, D> {
    fn drop(&mut self) {
        let _ = self.close();
    }
}
