//! Optional CPU pinning (`--cpu N`) and real-time scheduling (`--rt-priority N`).

/// Failure to pin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PinError {
    /// The requested core is not among those this process may use.
    #[error("cannot pin to CPU {cpu}: not available (this process may use {available} core(s))")]
    NoSuchCpu {
        /// The requested core.
        cpu: usize,
        /// Cores available.
        available: usize,
    },
    /// The OS refused the affinity change.
    #[error("cannot pin to CPU {cpu}: the OS refused")]
    Refused {
        /// The requested core.
        cpu: usize,
    },
}

use std::sync::atomic::{AtomicUsize, Ordering};

/// The core helper threads move to (`usize::MAX`: none, they stay where the loop is).
static HELPER_CPU: AtomicUsize = AtomicUsize::new(usize::MAX);

/// Pins the calling thread to core `cpu`; does nothing for `None`. Logs the outcome. Returns
/// whether it pinned. Helper threads spawned afterwards that call [`pin_helper_thread`] (the
/// CSV writer, the driver's peer watch) run on another core if there is one: the profile of
/// a lockstep run on one core showed the CSV writers taking 14 % of the loop's core while the
/// other core idled.
pub fn pin_to_cpu(cpu: Option<usize>) -> Result<bool, PinError> {
    let Some(cpu) = cpu else {
        tracing::info!("not pinned to a CPU");
        return Ok(false);
    };
    let cores = core_affinity::get_core_ids().unwrap_or_default();
    let Some(core) = cores.iter().copied().find(|c| c.id == cpu) else {
        tracing::warn!(cpu, available = cores.len(), "requested CPU not available");
        return Err(PinError::NoSuchCpu {
            cpu,
            available: cores.len(),
        });
    };
    if core_affinity::set_for_current(core) {
        let helper = cores.iter().map(|c| c.id).find(|&id| id != cpu);
        HELPER_CPU.store(helper.unwrap_or(usize::MAX), Ordering::Relaxed);
        tracing::info!(cpu, helper_cpu = helper, "pinned to CPU");
        Ok(true)
    } else {
        tracing::warn!(cpu, "pinning to CPU refused by the OS");
        Err(PinError::Refused { cpu })
    }
}

/// Moves the calling helper thread off the loop's core, to the core [`pin_to_cpu`] chose
/// (another core than the loop's); does nothing when the loop is not pinned or there is no
/// other core. Returns the core it moved to.
pub fn pin_helper_thread() -> Option<usize> {
    let cpu = HELPER_CPU.load(Ordering::Relaxed);
    if cpu == usize::MAX {
        return None;
    }
    core_affinity::set_for_current(core_affinity::CoreId { id: cpu }).then_some(cpu)
}

/// Puts the calling thread under `SCHED_FIFO` at `priority` (1-99); `None` or 0 does
/// nothing. Call it on the loop thread *after* spawning helper threads (the CSV writer),
/// which should stay ordinary: they must not compete with the loop.
///
/// Under `SCHED_FIFO` the loop preempts every ordinary process on its core (a compiler, a
/// browser), which is what keeps a shared 2-core machine from delaying the control cycle;
/// the kernel's RT throttling (95 % by default) still protects the machine. Refusal (no
/// `CAP_SYS_NICE`, `RLIMIT_RTPRIO` 0) is not an error: the process logs it and runs as an
/// ordinary one. Returns whether the policy was applied.
pub fn set_realtime_priority(priority: Option<u8>) -> bool {
    use thread_priority::{
        set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy,
        ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    let Some(p) = priority.filter(|&p| p > 0) else {
        tracing::info!("ordinary scheduling (no --rt-priority)");
        return false;
    };
    let value = match ThreadPriorityValue::try_from(p.min(99)) {
        Ok(v) => v,
        Err(e) => {
            tracing::warn!(priority = p, "invalid real-time priority: {e}");
            return false;
        }
    };
    match set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        Ok(()) => {
            tracing::info!(priority = p, "loop thread runs SCHED_FIFO");
            true
        }
        Err(e) => {
            tracing::warn!(
                priority = p,
                "SCHED_FIFO refused ({e:?}; needs CAP_SYS_NICE or an rtprio limit): \
                 running with ordinary scheduling"
            );
            false
        }
    }
}

/// Niceness [`raise_ordinary_priority`] asks for.
pub const ONLOOKER_NICE: i32 = -10;

/// Gives the calling thread nice [`ONLOOKER_NICE`] under ordinary scheduling: a helper that
/// must keep up with the loop (the recorder) then outweighs the CSV writers and other
/// ordinary processes on its core ten to one, and still never preempts a `SCHED_FIFO` stage
/// where it shares a core with one. Refusal (no `CAP_SYS_NICE`) is logged; the thread keeps
/// its niceness. Returns whether it was applied.
pub fn raise_ordinary_priority() -> bool {
    use thread_priority::{
        set_thread_priority_and_policy, thread_native_id, NormalThreadSchedulePolicy,
        ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    // thread-priority maps 0..=99 onto nice 19..=-20 for normal policies; 72 is nice -10.
    let Ok(value) = ThreadPriorityValue::try_from(72u8) else {
        return false;
    };
    match set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    ) {
        Ok(()) => {
            tracing::info!(nice = ONLOOKER_NICE, "ordinary scheduling, raised weight");
            true
        }
        Err(e) => {
            tracing::warn!("nice {ONLOOKER_NICE} refused ({e:?}): running at nice 0");
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's nice value (field 19 of /proc/thread-self/stat).
    fn own_nice() -> i32 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap_or_default();
        let after_comm = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
        after_comm
            .split_whitespace()
            .nth(16)
            .and_then(|v| v.parse().ok())
            .unwrap_or(i32::MIN)
    }

    #[test]
    fn a_raised_ordinary_priority_is_nice_minus_ten_or_refused_and_unchanged() {
        // On a thread of its own: the test harness's threads keep their niceness.
        std::thread::spawn(|| {
            let before = own_nice();
            let applied = raise_ordinary_priority();
            let after = own_nice();
            if applied {
                assert_eq!(after, ONLOOKER_NICE);
            } else {
                assert_eq!(after, before);
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn none_does_nothing_and_absurd_cpu_is_refused() {
        assert_eq!(pin_to_cpu(None), Ok(false));
        assert!(matches!(
            pin_to_cpu(Some(100_000)),
            Err(PinError::NoSuchCpu { cpu: 100_000, .. })
        ));
    }
}
