//! Before the first real-time run: the host's wake-up jitter on the cores the processes use
//! (`arm_ipc::preflight`), and whether a host pause could trip the command watchdog.

use std::time::Duration;

use arm_control::config::Scenario;
use arm_ipc::preflight::{self, HostJitter};
use arm_report::summary::Host;
use arm_schema::Topology;

use crate::args::Args;
use crate::placement::{stage_priority, Pins};

/// The cores the preflight measures for a placement: the distinct pinned cores, plus 0 and
/// 1 (those that exist) where a process is not pinned and may run anywhere.
pub fn preflight_cpus(pins: &Pins, available: &[usize]) -> Vec<usize> {
    let cpus = pins.all();
    let mut v: Vec<usize> = cpus.iter().flatten().copied().collect();
    if cpus.iter().any(Option::is_none) {
        v.extend(available.iter().copied().filter(|&c| c < 2));
    }
    v.sort_unstable();
    v.dedup();
    if v.is_empty() {
        v.push(available.first().copied().unwrap_or(0));
    }
    v
}

/// Whether a host pause can trip the command watchdog. The simulated arm on the core of
/// both its peers is paused with them (its time stands still too), so it cannot; a real
/// arm, or peers on another core (or unpinned), can.
pub fn preflight_exposed(driver: &str, pins: &Pins) -> bool {
    let drv = pins.driver();
    driver != "sim" || drv.is_none() || pins.all().iter().any(|&c| c != drv)
}

/// The preflight's figures as `summary.json` records them, with the steal during the run.
pub fn host_figures(j: &HostJitter, steal_pct_during_run: Option<f64>) -> Host {
    Host {
        preflight: j.clone(),
        steal_pct_during_run,
    }
}

/// Measures the host's wake-up jitter on the processes' cores and prints the verdict.
/// `None` when it could not measure (said on stderr; the runs go ahead).
pub fn run_preflight(args: &Args, topology: &Topology, scenario: &Scenario) -> Option<HostJitter> {
    let pins = Pins::of_args(args, topology);
    let available: Vec<usize> = core_affinity::get_core_ids()
        .unwrap_or_default()
        .iter()
        .map(|c| c.id)
        .collect();
    let measured = preflight_cpus(&pins, &available);
    let period = Duration::from_secs_f64(scenario.dt());
    let timeout = period * scenario.safety.command_timeout_periods;
    match preflight::measure(
        &measured,
        period,
        Duration::from_secs_f64(args.preflight_s),
        i32::from(stage_priority(
            args.effective_rt_priority(),
            topology.driver(),
        )),
    ) {
        Ok(j) => {
            let exposed = preflight_exposed(&args.driver, &pins);
            eprintln!(
                "arm-launch: preflight: {}",
                preflight::verdict(&j, timeout, exposed)
            );
            Some(j)
        }
        Err(e) => {
            eprintln!("arm-launch: preflight: not measured: {e}");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arm_ipc::launch::Placement;

    fn pins(driver: Option<usize>, estimator: Option<usize>, controller: Option<usize>) -> Pins {
        Pins::new(vec![
            ("driver".into(), driver),
            ("estimator".into(), estimator),
            ("controller".into(), controller),
        ])
    }

    #[test]
    fn preflight_cores_and_exposure_follow_the_placement() {
        let avail = [0, 1];
        let same = Pins::preset(&Topology::default_loop(), Placement::SameCore);
        assert_eq!(preflight_cpus(&same, &avail), vec![0]);
        assert!(!preflight_exposed("sim", &same));
        assert!(preflight_exposed("udp", &same));
        let spread = pins(Some(0), Some(1), Some(0));
        assert_eq!(preflight_cpus(&spread, &avail), vec![0, 1]);
        assert!(preflight_exposed("sim", &spread));
        assert!(preflight_exposed("sim", &pins(Some(1), Some(0), Some(0))));
        let none = pins(None, None, None);
        assert_eq!(preflight_cpus(&none, &avail), vec![0, 1]);
        assert_eq!(preflight_cpus(&none, &[0]), vec![0]);
        assert!(preflight_exposed("sim", &none));
        assert_eq!(
            preflight_cpus(&pins(Some(3), None, None), &[0, 1, 2, 3]),
            vec![0, 1, 3]
        );
    }

    #[test]
    fn host_figures_copy_the_preflight_and_the_verdict_reads_them() {
        let j = HostJitter {
            duration_s: 60.0,
            period_ns: 1_000_000,
            wakeups: 60_000,
            late_p50_ns: 55_000,
            late_p99_ns: 190_000,
            late_p9999_ns: 9_200_000,
            late_max_ns: 25_000_000,
            late_over_period: 3,
            late_over_period_ns: vec![25_000_000, 21_000_000, 9_200_000],
            steal_pct: None,
            cpus: vec![0],
        };
        let h = host_figures(&j, Some(0.25));
        assert_eq!(
            (
                h.preflight.late_p9999_ns,
                h.preflight.late_max_ns,
                h.preflight.late_over_period,
                h.preflight.cpus.clone()
            ),
            (9_200_000, 25_000_000, 3, vec![0])
        );
        assert_eq!(h.preflight, j);
        assert_eq!(h.steal_pct_during_run, Some(0.25));
        let timeout = Duration::from_millis(20);
        assert_eq!(preflight::trips_per_hour(&j, timeout), Some(120.0));
        assert_eq!(
            preflight::verdict(&j, timeout, true),
            "this host paused 9.2 ms at p99.99 (max 25 ms) in 60.0 s; a 20-period (20 ms) \
             watchdog would trip about every 30 s"
        );
        let same_core = preflight::verdict(&j, timeout, false);
        assert!(
            same_core.contains("cannot trip the 20-period (20 ms) watchdog"),
            "{same_core}"
        );
    }
}
