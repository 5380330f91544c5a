//! `--param-script`: live parameter changes at given cycles, made through `arm/params` exactly
//! as `arm-param set --at-cycle` makes them, before the driver's first sample. The same
//! script therefore gives the same run: in lockstep, byte for byte.
//!
//! ```toml
//! [[change]]
//! at_cycle = 5000
//! name = "ndo.c"
//! value = 30
//!
//! [[change]]
//! at_cycle = 12000
//! name = "lqr.setpoint_rad"
//! value = [0.2, 0.0]
//! ```
//!
//! Values may be written as TOML strings (`"0.2,0"`), numbers, booleans (compensation) or
//! arrays of numbers. A goal is the change `motion.goal` (the scenario needs a `[motion]`),
//! its value a posture (`[0.5, 0.2]`) or a path in `arm-move`'s text form
//! (`"0.5,0.2@2;0,0"`: waypoints separated by `;`, `@t` seconds after the goal starts); it
//! takes over at its cycle like an `arm-move` goal, and is planned and checked here first with
//! the same planner. The whole script is validated against the scenario when the launcher
//! starts, before any process: change after change with the rules `arm-param` gets (the NDO
//! gain inside the sampled loop's window included), every cycle inside the run, and no more
//! changes than a stage holds waiting (`arm_stage::params::SCHEDULE_DEPTH`).

use std::path::Path;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use arm_control::config::Scenario;
use arm_control::design::Design;
use arm_control::goal::GOAL_PARAM;
use arm_control::live::LiveParam;
use arm_control::motion::{live, Tracking};
use arm_stage::params::{ParamClient, SCHEDULE_DEPTH};
use serde::Deserialize;

/// How long the stages may take to answer (they are starting up).
const STAGES_READY: Duration = Duration::from_secs(10);

/// A change script.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamScript {
    /// The changes, in cycle order.
    #[serde(default)]
    pub change: Vec<ScriptedChange>,
}

/// One scripted change.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptedChange {
    /// The cycle it takes effect at.
    pub at_cycle: u64,
    /// The parameter.
    pub name: String,
    /// Its value.
    pub value: toml::Value,
}

impl ScriptedChange {
    /// The value as `arm-param` takes it.
    pub fn value_text(&self) -> Result<String> {
        let one = |v: &toml::Value| -> Result<String> {
            Ok(match v {
                toml::Value::String(s) => s.clone(),
                toml::Value::Integer(i) => i.to_string(),
                toml::Value::Float(f) => f.to_string(),
                toml::Value::Boolean(b) => if *b { "on" } else { "off" }.to_owned(),
                other => bail!(
                    "{}: value {other} is not a number, string or boolean",
                    self.name
                ),
            })
        };
        match &self.value {
            toml::Value::Array(items) => {
                Ok(items.iter().map(one).collect::<Result<Vec<_>>>()?.join(","))
            }
            v => one(v),
        }
    }
}

impl ParamScript {
    /// Reads `path` and validates every change, in order, on `s`, for a run of `cycles`.
    pub fn load(path: &Path, s: &Scenario, cycles: u64) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the parameter script {}", path.display()))?;
        let script: Self = toml::from_str(&text)
            .with_context(|| format!("parameter script {}", path.display()))?;
        script
            .validate(s, cycles)
            .with_context(|| format!("parameter script {}", path.display()))?;
        Ok(script)
    }

    /// Every change valid on the scenario after the ones before it, cycles not decreasing and
    /// inside a run of `cycles` (0..cycles), at most [`SCHEDULE_DEPTH`] changes (the stages
    /// hold them all before the driver's first sample).
    pub fn validate(&self, s: &Scenario, cycles: u64) -> Result<()> {
        if self.change.len() > SCHEDULE_DEPTH {
            bail!(
                "{} changes, but a stage holds at most {SCHEDULE_DEPTH} waiting for their cycle",
                self.change.len()
            );
        }
        let mut s = s.clone();
        let mut last = 0;
        let mut motion: Option<Tracking> = None;
        for (i, c) in self.change.iter().enumerate() {
            if c.at_cycle >= cycles {
                bail!(
                    "change {} (at_cycle {}) is after the run's end: the run has {cycles} \
                     cycles (0..{cycles})",
                    i + 1,
                    c.at_cycle
                );
            }
            if c.at_cycle < last {
                bail!(
                    "change {} (at_cycle {}) comes before the one above it",
                    i + 1,
                    c.at_cycle
                );
            }
            last = c.at_cycle;
            let v = c.value_text()?;
            if c.name == GOAL_PARAM {
                let t = match motion.take() {
                    Some(t) => t,
                    None => {
                        let d = Design::new(&s).context("designing the scenario")?;
                        Tracking::of_scenario(&s, &d)?.with_context(|| {
                            format!(
                                "change {}: {GOAL_PARAM} needs a [motion] section in the \
                                 scenario (its limits and tolerances)",
                                i + 1
                            )
                        })?
                    }
                };
                let p = live::plan(&s, &t, &v, c.at_cycle, None).map_err(|why| {
                    anyhow::anyhow!("change {} ({GOAL_PARAM} = {v}): {why}", i + 1)
                })?;
                motion = Some((*p.tracking).clone());
                continue;
            }
            s = LiveParam::change(&s, &c.name, &v)
                .with_context(|| format!("change {} ({} = {v})", i + 1, c.name))?
                .scenario;
        }
        Ok(())
    }

    /// Makes the changes on the stages of `domain` (started, the driver not yet).
    pub fn apply(&self, domain: &str) -> Result<()> {
        if self.change.is_empty() {
            return Ok(());
        }
        let client = ParamClient::open(domain, "arm-param-launch", STAGES_READY)?;
        for c in &self.change {
            let v = c.value_text()?;
            let out = if c.name == GOAL_PARAM {
                client.set_exact(&c.name, &v, c.at_cycle)
            } else {
                client.set(&c.name, &v, Some(c.at_cycle))
            }
            .with_context(|| format!("{} = {v} at cycle {}", c.name, c.at_cycle))?;
            eprintln!(
                "arm-launch: {} at cycle {} (epoch {})",
                out.description, c.at_cycle, out.epoch
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn parse(t: &str) -> ParamScript {
        toml::from_str(t).unwrap()
    }

    #[test]
    fn values_of_every_toml_kind_become_arm_param_text() {
        let s = parse(
            r#"
            [[change]]
            at_cycle = 10
            name = "ndo.c"
            value = 30
            [[change]]
            at_cycle = 20
            name = "ndo.compensation"
            value = false
            [[change]]
            at_cycle = 20
            name = "lqr.setpoint_rad"
            value = [0.2, 0.0]
            [[change]]
            at_cycle = 30
            name = "ndo.c"
            value = "12.5"
            "#,
        );
        let v: Vec<String> = s.change.iter().map(|c| c.value_text().unwrap()).collect();
        assert_eq!(v, ["30", "off", "0.2,0", "12.5"]);
        s.validate(&Scenario::paper_two_link(), 100).unwrap();
    }

    #[test]
    fn a_change_after_the_end_or_too_many_changes_are_refused() {
        let paper = Scenario::paper_two_link();
        let one = |at: u64| format!("[[change]]\nat_cycle = {at}\nname = \"ndo.c\"\nvalue = 30\n");
        parse(&one(99)).validate(&paper, 100).unwrap();
        let e = parse(&one(100))
            .validate(&paper, 100)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("change 1 (at_cycle 100) is after the run's end"),
            "{e}"
        );
        // TOML integers are i64: the largest a script can hold is refused as after the end,
        // and u64::MAX (the "next cycle" sentinel) does not even parse.
        let e = parse(&one(i64::MAX as u64))
            .validate(&paper, 100)
            .unwrap_err()
            .to_string();
        assert!(e.contains("after the run's end"), "{e}");
        assert!(toml::from_str::<ParamScript>(&one(u64::MAX)).is_err());
        let many: String = (0..=SCHEDULE_DEPTH as u64).map(one).collect();
        let e = parse(&many).validate(&paper, 100).unwrap_err().to_string();
        assert!(
            e.contains("17 changes, but a stage holds at most 16"),
            "{e}"
        );
        let e = parse("[[change]]\nat_cycle = 1\nname = \"ndo.c\"\nvalue = 1e20\n")
            .validate(&paper, 100)
            .unwrap_err();
        assert!(
            format!("{e:#}").contains("outside the admissible window"),
            "{e:#}"
        );
    }

    #[test]
    fn a_bad_change_or_order_is_refused_naming_the_change() {
        let paper = Scenario::paper_two_link();
        let e = parse(
            "[[change]]\nat_cycle = 10\nname = \"ndo.c\"\nvalue = 30\n\
             [[change]]\nat_cycle = 20\nname = \"ndo.c\"\nvalue = 3\n",
        )
        .validate(&paper, 100)
        .unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.contains("change 2 (ndo.c = 3)"), "{msg}");
        assert!(msg.contains("below the tight stability bound"), "{msg}");
        let e = parse(
            "[[change]]\nat_cycle = 20\nname = \"ndo.c\"\nvalue = 30\n\
             [[change]]\nat_cycle = 10\nname = \"ndo.c\"\nvalue = 40\n",
        )
        .validate(&paper, 100)
        .unwrap_err();
        assert!(e.to_string().contains("comes before"), "{e}");
        assert!(toml::from_str::<ParamScript>("[[change]]\nat = 1\n").is_err());
    }
}
