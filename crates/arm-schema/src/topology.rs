//! The loop's topology as data: which processes make up the control loop, what each one
//! receives and publishes, its priority step and core, and the names of the files it
//! writes. The launcher spawns from it, the merge reads the files it names, and the
//! recorder, `arm-top` and the benchmark take their lists from it, so a new stage is a new
//! row (and its binary), not an edit in six places.
//!
//! The default loop is `config/topology.toml`, embedded here ([`Topology::default_loop`]);
//! `arm-launch --topology FILE` runs another one. A table is checked as a whole before
//! anything starts ([`Topology::from_toml`]): one driver, one publisher per service, every
//! input fed by exactly one output of the same contract, the services forming one ring
//! through the driver, priorities rising along the ring.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

/// The default loop's table (driver → estimator → controller → driver).
pub const DEFAULT_TOPOLOGY_TOML: &str = include_str!("../../../config/topology.toml");

/// The largest priority step of a role: the launcher's base priority is capped so that the
/// highest step still fits SCHED_FIFO's 99.
pub const MAX_PRIORITY_STEP: u8 = 9;

/// What a role is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoleKind {
    /// Owns the clock and the arm (the SDK's `driver_main`); exactly one per loop.
    Driver,
    /// Answers each input sample with one output sample (`stage_main`).
    Stage,
}

/// A sample type of the wire contract (`shared-types`), by its Rust name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Contract {
    /// `shared_types::SensorSample`, what a driver publishes.
    SensorSample,
    /// `shared_types::StateEstimate`.
    StateEstimate,
    /// `shared_types::TorqueCommand`, what a driver applies.
    TorqueCommand,
}

/// One end of a hop: a publish-subscribe service and the contract type it carries.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Port {
    /// The iceoryx2 service name (`arm/sensor`).
    pub service: String,
    /// The sample type on it.
    pub contract: Contract,
}

/// A role's core per `--placement` preset (`none` pins nothing).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Cores {
    /// `--placement same-core`.
    pub same_core: usize,
    /// `--placement driver-alone`.
    pub driver_alone: usize,
    /// `--placement spread`.
    pub spread: usize,
}

/// One process of the loop.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoleSpec {
    /// The role's name (`estimator`); its stderr goes to `<name>.log`.
    pub name: String,
    /// Driver or stage.
    pub kind: RoleKind,
    /// Its executable: a name next to the launcher, or a path.
    pub binary: String,
    /// Its iceoryx2 node name (a driver's is this plus `-<driver name>`).
    pub node: String,
    /// What it subscribes to.
    pub input: Port,
    /// What it publishes.
    pub output: Port,
    /// SCHED_FIFO priority above the base priority.
    pub priority_step: u8,
    /// Its core per placement preset.
    pub cores: Cores,
    /// Its CSV log in the run's folder.
    pub log: String,
    /// Its typed summary in the run's folder.
    pub summary: String,
    /// Arguments the launcher adds for this role (`{ndo}`: `on` or `off`, the run's NDO
    /// setting).
    #[serde(default)]
    pub args: Vec<String>,
}

/// The loop: its roles in data-flow order, the driver first.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Topology {
    roles: Vec<RoleSpec>,
}

/// A table that cannot be a loop, with the role or field at fault.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopologyError(pub String);

impl fmt::Display for TopologyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "topology: {}", self.0)
    }
}

impl std::error::Error for TopologyError {}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TopologyFile {
    role: Vec<RoleSpec>,
}

fn err<T>(msg: impl Into<String>) -> Result<T, TopologyError> {
    Err(TopologyError(msg.into()))
}

impl Topology {
    /// The default loop (`config/topology.toml`).
    pub fn default_loop() -> Self {
        // The embedded table is checked by this crate's tests.
        Self::from_toml(DEFAULT_TOPOLOGY_TOML).expect("config/topology.toml is a valid loop")
    }

    /// Reads and checks a table from a file.
    pub fn load(path: &Path) -> Result<Self, TopologyError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| TopologyError(format!("reading {}: {e}", path.display())))?;
        Self::from_toml(&text).map_err(|e| TopologyError(format!("{}: {}", path.display(), e.0)))
    }

    /// Parses and checks a table.
    pub fn from_toml(text: &str) -> Result<Self, TopologyError> {
        let file: TopologyFile = toml::from_str(text).map_err(|e| TopologyError(e.to_string()))?;
        Self::new(file.role)
    }

    /// Checks `roles` as a loop and orders them from the driver along the data flow.
    pub fn new(roles: Vec<RoleSpec>) -> Result<Self, TopologyError> {
        for r in &roles {
            check_role(r)?;
        }
        check_unique(&roles)?;
        let ring = ring_order(&roles)?;
        let roles: Vec<RoleSpec> = ring.into_iter().map(|i| roles[i].clone()).collect();
        check_priorities(&roles)?;
        Ok(Self { roles })
    }

    /// Every role, the driver first, then the stages in data-flow order.
    pub fn roles(&self) -> &[RoleSpec] {
        &self.roles
    }

    /// The driver's row.
    pub fn driver(&self) -> &RoleSpec {
        &self.roles[0]
    }

    /// The stages in data-flow order (the first one takes the driver's samples).
    pub fn stages(&self) -> &[RoleSpec] {
        &self.roles[1..]
    }

    /// The role named `name`.
    pub fn role(&self, name: &str) -> Option<&RoleSpec> {
        self.roles.iter().find(|r| r.name == name)
    }

    /// The role a node belongs to, by its node name (a driver's carries a `-<name>` suffix).
    pub fn role_of_node(&self, node: &str) -> Option<&RoleSpec> {
        self.roles.iter().find(|r| {
            node == r.node
                || (r.kind == RoleKind::Driver
                    && node
                        .strip_prefix(r.node.as_str())
                        .is_some_and(|rest| rest.starts_with('-')))
        })
    }

    /// The three services an onlooker (`arm-top`) watches to see the loop whole: what the
    /// driver publishes, the estimate that the stage commanding the driver acts on, and the
    /// command the driver applies.
    pub fn watched_services(&self) -> [&str; 3] {
        let driver = self.driver();
        let commander = self
            .stages()
            .iter()
            .find(|r| r.output.service == driver.input.service);
        // The ring is checked in `new`, so a commander exists; its input is an estimate in
        // any loop that has one, else the last estimate published along the ring.
        let estimate = commander
            .filter(|r| r.input.contract == Contract::StateEstimate)
            .map(|r| r.input.service.as_str())
            .or_else(|| {
                self.roles
                    .iter()
                    .rev()
                    .find(|r| r.output.contract == Contract::StateEstimate)
                    .map(|r| r.output.service.as_str())
            })
            .unwrap_or("");
        [
            driver.output.service.as_str(),
            estimate,
            driver.input.service.as_str(),
        ]
    }

    /// The highest priority step of the table.
    pub fn max_priority_step(&self) -> u8 {
        self.roles
            .iter()
            .map(|r| r.priority_step)
            .max()
            .unwrap_or(0)
    }
}

impl RoleSpec {
    /// Its core under a placement preset (`"same-core"`, `"driver-alone"`, `"spread"`;
    /// anything else pins nothing).
    pub fn core(&self, placement: &str) -> Option<usize> {
        match placement {
            "same-core" => Some(self.cores.same_core),
            "driver-alone" => Some(self.cores.driver_alone),
            "spread" => Some(self.cores.spread),
            _ => None,
        }
    }
}

fn plain_name(what: &str, role: &str, v: &str) -> Result<(), TopologyError> {
    let ok = !v.is_empty()
        && v.len() <= 64
        && v.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !v.starts_with('.');
    if ok {
        Ok(())
    } else {
        err(format!(
            "role {role:?}: {what} {v:?} must be 1-64 characters of a-z, 0-9, '-', '_', '.', \
             not starting with '.'"
        ))
    }
}

fn check_role(r: &RoleSpec) -> Result<(), TopologyError> {
    plain_name("name", &r.name, &r.name)?;
    plain_name("node", &r.name, &r.node)?;
    plain_name("log", &r.name, &r.log)?;
    plain_name("summary", &r.name, &r.summary)?;
    if r.binary.trim().is_empty() {
        return err(format!("role {:?}: binary is empty", r.name));
    }
    for (what, p) in [("input", &r.input), ("output", &r.output)] {
        let ok = !p.service.is_empty()
            && p.service.len() <= 128
            && p.service
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '/' | '_' | '-'));
        if !ok {
            return err(format!(
                "role {:?}: {what} service {:?} must be 1-128 characters of a-z, 0-9, '/', \
                 '_', '-'",
                r.name, p.service
            ));
        }
    }
    if r.priority_step > MAX_PRIORITY_STEP {
        return err(format!(
            "role {:?}: priority_step {} is above {MAX_PRIORITY_STEP}",
            r.name, r.priority_step
        ));
    }
    if r.kind == RoleKind::Driver
        && (r.input.contract != Contract::TorqueCommand
            || r.output.contract != Contract::SensorSample)
    {
        return err(format!(
            "role {:?}: a driver takes TorqueCommand and publishes SensorSample (the driver \
             contract), not {:?} and {:?}",
            r.name, r.input.contract, r.output.contract
        ));
    }
    Ok(())
}

/// A text field of a role, for the checks over all roles.
type Field = fn(&RoleSpec) -> &str;

fn check_unique(roles: &[RoleSpec]) -> Result<(), TopologyError> {
    let drivers = roles.iter().filter(|r| r.kind == RoleKind::Driver).count();
    if drivers != 1 {
        return err(format!(
            "a loop has exactly one driver, this table has {drivers}"
        ));
    }
    let fields: [(&str, Field); 5] = [
        ("name", |r| &r.name),
        ("node", |r| &r.node),
        ("log", |r| &r.log),
        ("summary", |r| &r.summary),
        ("output service", |r| &r.output.service),
    ];
    for (what, get) in fields {
        let mut seen = BTreeSet::new();
        for r in roles {
            if !seen.insert(get(r)) {
                return err(format!("{what} {:?} is used by two roles", get(r)));
            }
        }
    }
    Ok(())
}

/// The roles' indices from the driver along the data flow, if the services form one ring
/// through every role.
fn ring_order(roles: &[RoleSpec]) -> Result<Vec<usize>, TopologyError> {
    let publisher: BTreeMap<&str, usize> = roles
        .iter()
        .enumerate()
        .map(|(i, r)| (r.output.service.as_str(), i))
        .collect();
    let mut consumer: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, r) in roles.iter().enumerate() {
        let Some(&p) = publisher.get(r.input.service.as_str()) else {
            return err(format!(
                "role {:?}: nobody publishes its input {:?}",
                r.name, r.input.service
            ));
        };
        if roles[p].output.contract != r.input.contract {
            return err(format!(
                "role {:?} expects {:?} on {:?}, but {:?} publishes {:?} there",
                r.name, r.input.contract, r.input.service, roles[p].name, roles[p].output.contract
            ));
        }
        if let Some(other) = consumer.insert(r.input.service.as_str(), i) {
            return err(format!(
                "{:?} has two loop consumers, {:?} and {:?} (tools watch a service without \
                 being in the table)",
                r.input.service, roles[other].name, r.name
            ));
        }
    }
    let driver = roles
        .iter()
        .position(|r| r.kind == RoleKind::Driver)
        .unwrap_or(0);
    let mut order = vec![driver];
    let mut at = driver;
    loop {
        let Some(&next) = consumer.get(roles[at].output.service.as_str()) else {
            return err(format!(
                "nobody consumes {:?} ({:?}'s output)",
                roles[at].output.service, roles[at].name
            ));
        };
        if next == driver {
            break;
        }
        order.push(next);
        at = next;
    }
    if order.len() != roles.len() {
        let off: Vec<&str> = roles
            .iter()
            .enumerate()
            .filter(|(i, _)| !order.contains(i))
            .map(|(_, r)| r.name.as_str())
            .collect();
        return err(format!("roles {off:?} are not on the driver's loop"));
    }
    Ok(order)
}

/// Each hop wakes a higher priority than the one it leaves (on one core the woken process
/// runs at once), and the driver runs above every stage so that its watchdog runs whatever
/// they do.
fn check_priorities(ring: &[RoleSpec]) -> Result<(), TopologyError> {
    let stages = &ring[1..];
    for w in stages.windows(2) {
        if w[1].priority_step <= w[0].priority_step {
            return err(format!(
                "role {:?} (priority_step {}) must run above {:?} ({}), its upstream",
                w[1].name, w[1].priority_step, w[0].name, w[0].priority_step
            ));
        }
    }
    let top = stages.iter().map(|r| r.priority_step).max().unwrap_or(0);
    if !stages.is_empty() && ring[0].priority_step <= top {
        return err(format!(
            "the driver {:?} (priority_step {}) must run above every stage (highest {top})",
            ring[0].name, ring[0].priority_step
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_loop_is_driver_estimator_controller() {
        let t = Topology::default_loop();
        let names: Vec<&str> = t.roles().iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["driver", "estimator", "controller"]);
        assert_eq!(t.driver().kind, RoleKind::Driver);
        assert_eq!(t.driver().core("same-core"), Some(0));
        assert_eq!(t.role("estimator").unwrap().core("spread"), Some(1));
        assert_eq!(t.role("estimator").unwrap().core("none"), None);
        assert_eq!(t.max_priority_step(), 2);
        assert_eq!(t.role_of_node("arm-driver-sim").unwrap().name, "driver");
        assert_eq!(t.role_of_node("arm-controller").unwrap().name, "controller");
        assert!(t.role_of_node("arm-controllerx").is_none());
        assert!(t.role_of_node("arm-estimator-2").is_none());
    }

    /// The default table with a pass-through filter between estimator and controller.
    fn four_stage() -> String {
        DEFAULT_TOPOLOGY_TOML.replace(
            "input = { service = \"arm/estimate\", contract = \"StateEstimate\" }\n\
             output = { service = \"arm/command\"",
            "input = { service = \"arm/estimate/filtered\", contract = \"StateEstimate\" }\n\
             output = { service = \"arm/command\"",
        ) + "\n[[role]]\nname = \"filter\"\nkind = \"stage\"\nbinary = \"/x/filter\"\n\
             node = \"arm-filter\"\n\
             input = { service = \"arm/estimate\", contract = \"StateEstimate\" }\n\
             output = { service = \"arm/estimate/filtered\", contract = \"StateEstimate\" }\n\
             priority_step = 1\ncores = { same-core = 0, driver-alone = 0, spread = 0 }\n\
             log = \"filter.csv\"\nsummary = \"filter_summary.json\"\n"
    }

    #[test]
    fn a_stage_inserted_anywhere_in_the_file_is_ordered_by_the_data_flow() {
        // Priorities are checked along the flow: the filter needs a step between the two.
        let text = four_stage();
        let e = Topology::from_toml(&text).unwrap_err();
        assert!(
            e.0.contains("\"controller\" (priority_step 1) must run above \"filter\""),
            "{e}"
        );
        let text = text
            .replace("priority_step = 1\ncores = { same-core = 0, driver-alone = 0, spread = 0 }\nlog = \"controller.csv\"",
                     "priority_step = 2\ncores = { same-core = 0, driver-alone = 0, spread = 0 }\nlog = \"controller.csv\"")
            .replacen("priority_step = 2\ncores = { same-core = 0, driver-alone = 1", "priority_step = 3\ncores = { same-core = 0, driver-alone = 1", 1);
        let t = Topology::from_toml(&text).unwrap();
        let names: Vec<&str> = t.roles().iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["driver", "estimator", "filter", "controller"]);
    }

    #[test]
    fn tables_that_are_no_loop_are_refused_naming_the_fault() {
        let cases: [(&str, &str, &str); 8] = [
            (
                "kind = \"driver\"",
                "kind = \"stage\"",
                "exactly one driver, this table has 0",
            ),
            (
                "kind = \"stage\"\nbinary = \"arm-estimator\"",
                "kind = \"driver\"\nbinary = \"arm-estimator\"",
                "a driver takes TorqueCommand",
            ),
            (
                "output = { service = \"arm/estimate\"",
                "output = { service = \"arm/sensor\"",
                "output service \"arm/sensor\" is used by two roles",
            ),
            (
                "input = { service = \"arm/estimate\"",
                "input = { service = \"arm/estimat\"",
                "nobody publishes its input \"arm/estimat\"",
            ),
            (
                "input = { service = \"arm/estimate\", contract = \"StateEstimate\"",
                "input = { service = \"arm/estimate\", contract = \"SensorSample\"",
                "expects SensorSample on \"arm/estimate\"",
            ),
            (
                "log = \"estimator.csv\"",
                "log = \"../estimator.csv\"",
                "log \"../estimator.csv\"",
            ),
            (
                "priority_step = 0",
                "priority_step = 12",
                "priority_step 12 is above 9",
            ),
            (
                "node = \"arm-controller\"",
                "node = \"arm-estimator\"",
                "node \"arm-estimator\" is used by two roles",
            ),
        ];
        for (from, to, want) in cases {
            let text = DEFAULT_TOPOLOGY_TOML.replacen(from, to, 1);
            assert_ne!(text, DEFAULT_TOPOLOGY_TOML, "{from}");
            let e = Topology::from_toml(&text).unwrap_err();
            assert!(e.to_string().contains(want), "{want}: {e}");
        }
        // A second reader of the sensor in the loop: a branch, not a ring.
        let e = Topology::from_toml(&four_stage().replace(
            "node = \"arm-filter\"\ninput = { service = \"arm/estimate\", contract = \"StateEstimate\" }",
            "node = \"arm-filter\"\ninput = { service = \"arm/sensor\", contract = \"SensorSample\" }",
        ))
        .unwrap_err();
        assert!(e.0.contains("two loop consumers"), "{e}");
        let e = Topology::from_toml("[[role]]\nname = 1\n").unwrap_err();
        assert!(e.0.contains("name"), "{e}");
        let e = Topology::from_toml(&format!("{DEFAULT_TOPOLOGY_TOML}\n[extra]\n")).unwrap_err();
        assert!(e.0.contains("extra"), "{e}");
    }
}
