//! Where and at which priority each process runs: the cores the topology gives each role
//! under the placement preset, with the `--cpu-*` / `--pin` overrides, and each role's
//! SCHED_FIFO step from the same table.

use arm_ipc::launch::Placement;
use arm_schema::{RoleSpec, Topology};

use crate::args::Args;

/// The core each role of the loop is pinned to (`None`: not pinned, the scheduler decides),
/// in the topology's order (the driver first).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pins {
    cores: Vec<(String, Option<usize>)>,
}

impl Pins {
    /// Given cores per role name, the driver first.
    #[cfg(test)]
    pub(crate) fn new(cores: Vec<(String, Option<usize>)>) -> Self {
        Self { cores }
    }

    /// The cores of a preset, from the table.
    pub fn preset(topology: &Topology, p: Placement) -> Self {
        let cores = topology
            .roles()
            .iter()
            .map(|r| (r.name.clone(), r.core(p.as_str())))
            .collect();
        Self { cores }
    }

    /// The preset of `args` with its overrides (`--pin ROLE=CORE`, and `--cpu-driver`,
    /// `--cpu-estimator`, `--cpu-controller` for the roles of those names), and cores this
    /// machine does not have left unpinned.
    pub fn of_args(args: &Args, topology: &Topology) -> Self {
        let machine = core_affinity::get_core_ids().map_or(1, |c| c.len());
        let mut pins = Self::preset(topology, args.placement());
        for (name, core) in &mut pins.cores {
            let named = match name.as_str() {
                "driver" => args.cpu_driver,
                "estimator" => args.cpu_estimator,
                "controller" => args.cpu_controller,
                _ => None,
            };
            let pinned = args
                .pins
                .iter()
                .rev()
                .find(|(r, _)| r == name)
                .map(|(_, c)| *c);
            *core = pinned.or(named).or(*core).filter(|&c| c < machine);
        }
        pins
    }

    /// The core of the role named `role`.
    pub fn of(&self, role: &str) -> Option<usize> {
        self.cores
            .iter()
            .find(|(r, _)| r == role)
            .and_then(|(_, c)| *c)
    }

    /// The driver's core (the table's first role).
    pub fn driver(&self) -> Option<usize> {
        self.cores.first().and_then(|(_, c)| *c)
    }

    /// Every role's core, the driver first.
    pub fn all(&self) -> Vec<Option<usize>> {
        self.cores.iter().map(|(_, c)| *c).collect()
    }

    /// A core none of the loop's processes is pinned to, for the recorder (`None` when
    /// each core has one of them, or nothing is pinned: then the scheduler places it, at
    /// ordinary priority below every `SCHED_FIFO` stage).
    pub fn spare_core(&self) -> Option<usize> {
        let cores = core_affinity::get_core_ids().map_or(1, |c| c.len());
        spare_of(&self.all(), cores)
    }
}

/// The lowest of `cores` cores that no entry of `pinned` is on, if any is pinned at all.
fn spare_of(pinned: &[Option<usize>], cores: usize) -> Option<usize> {
    if pinned.iter().all(Option::is_none) {
        return None;
    }
    (0..cores).find(|c| !pinned.contains(&Some(*c)))
}

/// The SCHED_FIFO priority of `role` on base priority `base` (0: ordinary scheduling for
/// all): the base plus the role's step in the table. The table has downstream run higher
/// (each hop wakes a higher priority, which on one core runs at once) and the driver on
/// top, so that its watchdog runs whatever the stages do.
pub fn stage_priority(base: u8, role: &RoleSpec) -> u8 {
    if base == 0 {
        return 0;
    }
    base.saturating_add(role.priority_step).min(99)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::args::parse;

    #[test]
    fn presets_and_overrides() {
        let t = Topology::default_loop();
        let same = Pins::preset(&t, Placement::SameCore);
        assert_eq!(same.all(), [Some(0), Some(0), Some(0)]);
        assert_eq!(Pins::of_args(&parse(&[]), &t), same);
        let spread = Pins::of_args(&parse(&["--low-latency"]), &t);
        let cores = core_affinity::get_core_ids().map_or(1, |c| c.len());
        let one = if cores > 1 { Some(1) } else { None };
        assert_eq!(spread.all(), [Some(0), one, Some(0)]);
        assert_eq!(spread.of("estimator"), one);
        assert_eq!(
            Pins::preset(&t, Placement::DriverAlone).all(),
            [Some(1), Some(0), Some(0)]
        );
        assert_eq!(Pins::preset(&t, Placement::None).all(), [None, None, None]);
        let moved = Pins::of_args(
            &parse(&["--placement", "none", "--cpu-controller", "0"]),
            &t,
        );
        assert_eq!(moved.all(), [None, None, Some(0)]);
        let pinned = Pins::of_args(&parse(&["--placement", "none", "--pin", "estimator=0"]), &t);
        assert_eq!(pinned.all(), [None, Some(0), None]);
        // A core the machine does not have is not pinned.
        let far = Pins::of_args(&parse(&["--cpu-driver", "100000"]), &t);
        assert_eq!(far.driver(), None);
    }

    #[test]
    fn the_recorder_gets_a_core_without_a_loop_process_if_there_is_one() {
        assert_eq!(spare_of(&[Some(0), Some(0), Some(0)], 2), Some(1));
        assert_eq!(spare_of(&[Some(1), Some(0), Some(0)], 2), None);
        assert_eq!(spare_of(&[Some(1), Some(0), Some(0)], 4), Some(2));
        assert_eq!(spare_of(&[None, None, None], 2), None);
        assert_eq!(spare_of(&[Some(0), Some(0), Some(0)], 1), None);
    }

    #[test]
    fn downstream_stages_run_one_priority_step_higher_and_zero_stays_ordinary() {
        let t = Topology::default_loop();
        let role = |n: &str| t.role(n).unwrap();
        assert_eq!(stage_priority(20, role("estimator")), 20);
        assert_eq!(stage_priority(20, role("controller")), 21);
        assert_eq!(stage_priority(20, role("driver")), 22);
        assert_eq!(stage_priority(0, role("driver")), 0);
        assert_eq!(stage_priority(97, role("driver")), 99);
        // The base is capped so that the driver's step still fits.
        assert!(
            <Args as clap::Parser>::try_parse_from(["arm-launch", "--rt-priority", "98"]).is_err()
        );
    }
}
