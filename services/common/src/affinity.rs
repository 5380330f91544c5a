//! Optional CPU pinning (`--cpu N`).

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

/// Pins the calling thread (call it from `main` before spawning threads so they inherit it)
/// to core `cpu`; does nothing for `None`. Logs the outcome. Returns whether it pinned.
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
        tracing::info!(cpu, "pinned to CPU");
        Ok(true)
    } else {
        tracing::warn!(cpu, "pinning to CPU refused by the OS");
        Err(PinError::Refused { cpu })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn none_does_nothing_and_absurd_cpu_is_refused() {
        assert_eq!(pin_to_cpu(None), Ok(false));
        assert!(matches!(
            pin_to_cpu(Some(100_000)),
            Err(PinError::NoSuchCpu { cpu: 100_000, .. })
        ));
    }
}
