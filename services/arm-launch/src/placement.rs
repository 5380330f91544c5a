//! Where and at which priority each process runs: the cores of a placement preset with the
//! `--cpu-*` overrides, and the SCHED_FIFO step of each role.

use arm_ipc::launch::Placement;
use arm_schema::Role;

use crate::args::Args;

/// The core each process is pinned to (`None`: not pinned, the scheduler decides).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pins {
    /// The driver.
    pub driver: Option<usize>,
    /// The estimator.
    pub estimator: Option<usize>,
    /// The controller.
    pub controller: Option<usize>,
}

impl Pins {
    /// The cores of a preset (as `Placement`'s variants describe them).
    pub const fn preset(p: Placement) -> Self {
        let (driver, estimator, controller) = match p {
            Placement::SameCore => (Some(0), Some(0), Some(0)),
            Placement::DriverAlone => (Some(1), Some(0), Some(0)),
            Placement::Spread => (Some(0), Some(1), Some(0)),
            Placement::None => (None, None, None),
        };
        Self {
            driver,
            estimator,
            controller,
        }
    }

    /// The preset of `args` with its `--cpu-*` overrides, and cores this machine does not
    /// have left unpinned.
    pub fn of_args(args: &Args) -> Self {
        let preset = Self::preset(args.placement());
        let cores = core_affinity::get_core_ids().map_or(1, |c| c.len());
        let clamp = |c: Option<usize>| c.filter(|&c| c < cores);
        Self {
            driver: clamp(args.cpu_driver.or(preset.driver)),
            estimator: clamp(args.cpu_estimator.or(preset.estimator)),
            controller: clamp(args.cpu_controller.or(preset.controller)),
        }
    }

    /// The core of `role`.
    pub const fn of(&self, role: Role) -> Option<usize> {
        match role {
            Role::Driver => self.driver,
            Role::Estimator => self.estimator,
            Role::Controller => self.controller,
        }
    }

    /// All three, driver first.
    pub const fn all(&self) -> [Option<usize>; 3] {
        [self.driver, self.estimator, self.controller]
    }

    /// A core none of the three is pinned to, for the recorder (`None` when each core has
    /// one of them, or nothing is pinned: then the scheduler places it, at ordinary
    /// priority below every `SCHED_FIFO` stage).
    pub fn spare_core(&self) -> Option<usize> {
        let cores = core_affinity::get_core_ids().map_or(1, |c| c.len());
        spare_of(self.all(), cores)
    }
}

/// The lowest of `cores` cores that no entry of `pinned` is on, if any is pinned at all.
fn spare_of(pinned: [Option<usize>; 3], cores: usize) -> Option<usize> {
    if pinned.iter().all(Option::is_none) {
        return None;
    }
    (0..cores).find(|c| !pinned.contains(&Some(*c)))
}

/// The SCHED_FIFO priority of `role` on base priority `base` (0: ordinary scheduling for
/// all). Downstream runs higher: driver → estimator wakes a lower priority, estimator →
/// controller → driver each wake a higher one, which on one core runs at once. The driver
/// on top keeps its watchdog running whatever the other two do.
pub fn stage_priority(base: u8, role: Role) -> u8 {
    if base == 0 {
        return 0;
    }
    let step = match role {
        Role::Estimator => 0,
        Role::Controller => 1,
        Role::Driver => 2,
    };
    base.saturating_add(step).min(99)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::args::parse;

    #[test]
    fn presets_and_overrides() {
        let same = Pins::preset(Placement::SameCore);
        assert_eq!(same.all(), [Some(0), Some(0), Some(0)]);
        assert_eq!(Pins::of_args(&parse(&[])), same);
        let spread = Pins::of_args(&parse(&["--low-latency"]));
        let cores = core_affinity::get_core_ids().map_or(1, |c| c.len());
        let one = if cores > 1 { Some(1) } else { None };
        assert_eq!(spread.all(), [Some(0), one, Some(0)]);
        assert_eq!(spread.of(Role::Estimator), one);
        assert_eq!(
            Pins::preset(Placement::DriverAlone).all(),
            [Some(1), Some(0), Some(0)]
        );
        assert_eq!(Pins::preset(Placement::None).all(), [None, None, None]);
        let moved = Pins::of_args(&parse(&["--placement", "none", "--cpu-controller", "0"]));
        assert_eq!(moved.all(), [None, None, Some(0)]);
        // A core the machine does not have is not pinned.
        let far = Pins::of_args(&parse(&["--cpu-driver", "100000"]));
        assert_eq!(far.driver, None);
    }

    #[test]
    fn the_recorder_gets_a_core_without_a_loop_process_if_there_is_one() {
        assert_eq!(spare_of([Some(0), Some(0), Some(0)], 2), Some(1));
        assert_eq!(spare_of([Some(1), Some(0), Some(0)], 2), None);
        assert_eq!(spare_of([Some(1), Some(0), Some(0)], 4), Some(2));
        assert_eq!(spare_of([None, None, None], 2), None);
        assert_eq!(spare_of([Some(0), Some(0), Some(0)], 1), None);
    }

    #[test]
    fn downstream_stages_run_one_priority_step_higher_and_zero_stays_ordinary() {
        assert_eq!(stage_priority(20, Role::Estimator), 20);
        assert_eq!(stage_priority(20, Role::Controller), 21);
        assert_eq!(stage_priority(20, Role::Driver), 22);
        assert_eq!(stage_priority(0, Role::Driver), 0);
        assert_eq!(stage_priority(97, Role::Driver), 99);
        // The base is capped so that the driver's step still fits.
        assert!(
            <Args as clap::Parser>::try_parse_from(["arm-launch", "--rt-priority", "98"]).is_err()
        );
    }
}
