//! A process-wide, latched "stop requested" flag fed by SIGINT/SIGTERM.
//!
//! iceoryx2 catches SIGINT/SIGTERM itself (so that a Ctrl-C does not leave shared memory
//! behind) and reports them through `Node::wait` or `SignalHandler::termination_requested()`.
//! Both *consume* the signal: whoever asks first sees it, everyone else never does. This
//! module asks on everyone's behalf and latches the answer, so the endpoint waits, the main
//! loop and a logger thread all see the same stop.

use core::sync::atomic::{AtomicBool, Ordering};

use iceoryx2_bb_posix::signal::SignalHandler;

static STOP: AtomicBool = AtomicBool::new(false);

/// True once SIGINT or SIGTERM was received or [`request_stop`] was called. Cheap (an atomic
/// load, plus an uncontended lock inside iceoryx2 until the first stop); call it every cycle.
pub fn stop_requested() -> bool {
    if STOP.load(Ordering::Relaxed) {
        return true;
    }
    if SignalHandler::termination_requested() {
        STOP.store(true, Ordering::Relaxed);
        tracing::info!("termination signal received, stopping");
        return true;
    }
    false
}

/// Requests a stop from inside the process (e.g. the plant's last tick), as if SIGTERM had
/// been received. Cannot be undone.
pub fn request_stop() {
    STOP.store(true, Ordering::Relaxed);
}
