//! A process-wide, latched "stop requested" flag fed by SIGINT/SIGTERM.
//!
//! iceoryx2 catches SIGINT/SIGTERM itself (so that a Ctrl-C does not leave shared memory
//! behind) and reports them through `Node::wait` or `SignalHandler::termination_requested()`.
//! Both *consume* the signal, and both lock a process-wide mutex on every call, which the
//! loop would then share with any thread on the other core that asks too (a host pause of
//! that core while it holds the lock would stall the loop). So this module installs iceoryx2's
//! handlers first and then chains its own (`signal-hook`, which calls the previous handler)
//! that only sets an atomic flag: [`stop_requested`] is two atomic loads, the loop takes no
//! lock, and iceoryx2 still sees the signal. Everyone in the process sees the same stop.
//!
//! signal-hook installs its handlers with `SA_RESTART`, so a signal no longer cuts a blocking
//! wait short: the waits block in slices (20 ms for the endpoint waits, one period for the
//! tick timer) and look at the flag after each, which bounds how late a stop is noticed.

use core::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, LazyLock};

use iceoryx2_bb_posix::signal::SignalHandler;

/// Set once a stop was seen (or requested); checked first.
static STOP: AtomicBool = AtomicBool::new(false);

/// The flag the signal handlers set, and whether they could be installed.
struct Signals {
    flag: Arc<AtomicBool>,
    hooked: bool,
}

static SIGNALS: LazyLock<Signals> = LazyLock::new(|| {
    let flag = Arc::new(AtomicBool::new(false));
    // iceoryx2 installs its handlers (which do not chain) when its signal handler is first
    // used, so that goes first; a signal that came before is taken over here.
    if SignalHandler::termination_requested() {
        flag.store(true, Ordering::Relaxed);
    }
    let hooked = [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM]
        .into_iter()
        .all(|sig| signal_hook::flag::register(sig, Arc::clone(&flag)).is_ok());
    if !hooked {
        tracing::warn!("cannot install the SIGINT/SIGTERM flag; polling iceoryx2's handler");
    }
    Signals { flag, hooked }
});

/// Installs the SIGINT/SIGTERM handlers now (else the first [`stop_requested`] does), so that
/// a signal during start-up already ends the process through [`stop_requested`] rather than
/// killing it with its resources held.
pub fn install() {
    LazyLock::force(&SIGNALS);
}

/// True once SIGINT or SIGTERM was received or [`request_stop`] was called. Cheap and
/// lock-free (two atomic loads); call it every cycle.
pub fn stop_requested() -> bool {
    if STOP.load(Ordering::Relaxed) {
        return true;
    }
    let s = &*SIGNALS;
    let signalled =
        s.flag.load(Ordering::Relaxed) || (!s.hooked && SignalHandler::termination_requested());
    if signalled {
        STOP.store(true, Ordering::Relaxed);
        tracing::info!("termination signal received, stopping");
    }
    signalled
}

/// Requests a stop from inside the process (e.g. the driver's last tick), as if SIGTERM had
/// been received. Cannot be undone.
pub fn request_stop() {
    STOP.store(true, Ordering::Relaxed);
}
