//! What the report says about the machine and the host: the `machine` block (CPU, kernel,
//! build, load) and the hypervisor steal around each run.

use std::path::Path;
use std::process::Command;

use arm_ipc::CpuTimes;

use crate::run::Machine;
use crate::topology::available_cores;

/// The host's steal counters now (see [`arm_ipc::host`]).
pub fn read_steal() -> Option<CpuTimes> {
    CpuTimes::now()
}

/// Steal between two readings, % of all CPU time.
pub fn steal_pct(a: Option<CpuTimes>, b: Option<CpuTimes>) -> Option<f64> {
    a?.steal_pct(b?)
}

/// `/proc/loadavg`, trimmed (empty where there is none).
pub fn read_loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.trim().to_owned())
        .unwrap_or_default()
}

/// The machine block of the report; the end-of-run fields are filled in later.
pub fn machine(bin_dir: &Path) -> Machine {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cpu_model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_owned())
        .unwrap_or_else(|| "unknown".into());
    let os = std::fs::read_to_string("/etc/os-release")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("PRETTY_NAME="))
        .map(|s| s.trim_matches('"').to_owned())
        .unwrap_or_default();
    let cmd = |c: &str, a: &[&str]| -> Option<String> {
        let o = Command::new(c).args(a).output().ok()?;
        o.status
            .success()
            .then(|| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    let profile = bin_dir
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .filter(|f| f == "release" || f == "debug")
        .unwrap_or_else(|| "unknown".into());
    Machine {
        cpu_model,
        cores: available_cores(),
        kernel: std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_owned())
            .unwrap_or_default(),
        os,
        build_profile: profile,
        rustc: cmd("rustc", &["--version"]),
        git_commit: cmd("git", &["rev-parse", "HEAD"]),
        load_avg_start: read_loadavg(),
        load_avg_end: String::new(),
        host_steal_pct: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_a_percentage_of_the_interval() {
        let t = |total, steal| Some(CpuTimes { total, steal });
        assert_eq!(steal_pct(t(100, 5), t(300, 15)), Some(5.0));
        assert_eq!(steal_pct(None, t(1, 1)), None);
    }
}
