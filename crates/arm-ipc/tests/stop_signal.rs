//! SIGTERM reaches [`arm_ipc::stop_requested`] and iceoryx2's own handler alike. Its own
//! test binary: the stop it latches is process-wide.

use iceoryx2_bb_posix::signal::SignalHandler;
use nix::sys::signal::{raise, Signal};

#[test]
fn sigterm_sets_the_stop_flag_and_still_reaches_iceoryx2() {
    arm_ipc::stop::install();
    assert!(!arm_ipc::stop_requested());
    // Without the handlers this would end the test process.
    raise(Signal::SIGTERM).unwrap();
    assert!(arm_ipc::stop_requested());
    assert!(arm_ipc::stop_requested(), "the stop is latched");
    // The chained handler: iceoryx2 saw the signal too (its node waits report it).
    assert!(SignalHandler::termination_requested());
}
