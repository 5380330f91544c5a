//! What a user asks the arm to do: the scenario's `[motion]` section (per-joint limits,
//! tolerances, the torque kept for the NDO) and its goals (moves and multi-waypoint paths,
//! with optional times and velocities, or a cancel). Serde types and their checks only; the
//! planning is [`crate::motion`].

use arm_schema::config::{check_each, check_scalar, expand_per_link};
use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// `[motion]` of a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionConfig {
    /// Lower soft position limit per joint [rad] (1 or n values), inside
    /// `safety.position_limit_rad`: no reference leaves [soft_min, soft_max].
    pub soft_min_rad: Vec<f64>,
    /// Upper soft position limit per joint [rad] (1 or n values).
    pub soft_max_rad: Vec<f64>,
    /// Speed limit of the reference per joint [rad/s], > 0, at most
    /// `ndo.max_joint_speed_rad_s` (the speed the NDO's gain bound holds for).
    pub max_vel_rad_s: Vec<f64>,
    /// Acceleration limit per joint [rad/s²], > 0.
    pub max_acc_rad_s2: Vec<f64>,
    /// Jerk limit per joint [rad/s³], > 0.
    pub max_jerk_rad_s3: Vec<f64>,
    /// Drive torque per joint [N m] a reference may plan with (1 or n values; default: the
    /// smallest of `safety.torque_limit_nm` and `[plant.actuator] torque_limit_nm`).
    #[serde(default)]
    pub torque_limit_nm: Vec<f64>,
    /// Torque per joint kept free of the feed-forward [N m], >= 0 (default 0): what the NDO's
    /// compensation of the worst expected disturbance, friction and the feedback need.
    #[serde(default)]
    pub torque_reserve_nm: Vec<f64>,
    /// Largest |q − q_d| per joint while a goal runs [rad], > 0 (default: unchecked). Beyond
    /// it the goal is aborted and the arm holds where it is.
    #[serde(default)]
    pub path_tolerance_rad: Vec<f64>,
    /// Largest |q − q_goal| per joint at the goal's end [rad], > 0 (default 0.01).
    #[serde(default = "default_goal_tolerance")]
    pub goal_tolerance_rad: Vec<f64>,
    /// Time after the reference reached the goal within which every joint must be inside its
    /// goal tolerance [s], >= 0 (default 1).
    #[serde(default = "default_goal_time")]
    pub goal_time_s: f64,
    /// Flatness-based feed-forward of the nominal model on (default).
    #[serde(default = "yes")]
    pub feed_forward: bool,
    /// Spacing of the LQR and observer designs along a path [s], > 0; between two designs
    /// the gains are interpolated. 0: the set point's design throughout (fixed gains).
    #[serde(default = "default_schedule_step")]
    pub schedule_step_s: f64,
    /// The goals, in the order given (`[[motion.goal]]`).
    #[serde(default, rename = "goal")]
    pub goals: Vec<GoalSpec>,
}

fn default_goal_tolerance() -> Vec<f64> {
    vec![0.01]
}

fn default_goal_time() -> f64 {
    1.0
}

fn default_schedule_step() -> f64 {
    0.1
}

fn yes() -> bool {
    true
}

/// One goal of `[[motion.goal]]`, a script line or `arm-move`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalSpec {
    /// When it is given [s from the run's start] (scenario goals only; `arm-move` gives its
    /// goals at once).
    #[serde(default)]
    pub at_s: f64,
    /// The waypoints in order; the last one is the goal. Empty for a cancel.
    #[serde(default)]
    pub waypoints: Vec<Waypoint>,
    /// Stop the running goal: decelerate within the limits, then hold.
    #[serde(default)]
    pub cancel: bool,
}

/// A point of a path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Link angles [rad] (n values).
    pub q_rad: Vec<f64>,
    /// When to be there [s after the goal starts]; without it, as early as the limits and
    /// the torque budget allow.
    #[serde(default)]
    pub t_s: Option<f64>,
    /// Speed there [rad/s] (n values; default: at rest).
    #[serde(default)]
    pub vel_rad_s: Option<Vec<f64>>,
}

/// `[motion]` expanded to n values per joint and checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Soft lower position limit [rad].
    pub soft_min: Vec<f64>,
    /// Soft upper position limit [rad].
    pub soft_max: Vec<f64>,
    /// Speed, acceleration and jerk limits.
    pub vel: Vec<f64>,
    /// Acceleration limits [rad/s²].
    pub acc: Vec<f64>,
    /// Jerk limits [rad/s³].
    pub jerk: Vec<f64>,
    /// Drive torque a plan may use [N m].
    pub torque: Vec<f64>,
    /// Torque kept free of the feed-forward [N m].
    pub reserve: Vec<f64>,
    /// Path tolerance [rad] (infinite: unchecked).
    pub path_tolerance: Vec<f64>,
    /// Goal tolerance [rad].
    pub goal_tolerance: Vec<f64>,
    /// Time after a goal's reference ends to be inside the goal tolerance [s].
    pub goal_time: f64,
    /// The link speed the NDO's gain bound holds for (`ndo.max_joint_speed_rad_s`) [rad/s].
    pub ndo_speed: Vec<f64>,
}

impl MotionConfig {
    /// The per-joint values for an n-link arm whose drive limit is `drive_torque` (used
    /// where `torque_limit_nm` is not given), position limit `position_limit` and NDO speed
    /// bound `ndo_speed`; every value checked, the error naming the field.
    pub fn limits(
        &self,
        n: usize,
        drive_torque: &[f64],
        position_limit: &[f64],
        ndo_speed: &[f64],
    ) -> Result<Limits, ConfigError> {
        let per = |field: &str, v: &[f64]| -> Result<Vec<f64>, ConfigError> {
            let full = format!("motion.{field}");
            let e = expand_per_link(&full, v, n)?;
            check_each(&full, &e, |_| true, "finite")?;
            Ok(e)
        };
        let soft_min = per("soft_min_rad", &self.soft_min_rad)?;
        let soft_max = per("soft_max_rad", &self.soft_max_rad)?;
        for j in 0..n {
            let (lo, hi, lim) = (soft_min[j], soft_max[j], position_limit[j]);
            // Values are finite here (checked above), so the comparisons are total.
            if lo <= -lim || hi >= lim || lo >= hi {
                return Err(ConfigError::OutOfRange {
                    field: format!("motion.soft_min_rad/soft_max_rad[{j}]"),
                    value: if lo < hi { hi.max(-lo) } else { lo },
                    allowed: "soft_min < soft_max, both strictly inside ±safety.position_limit_rad",
                });
            }
        }
        let positive = |field: &str, v: &[f64]| -> Result<Vec<f64>, ConfigError> {
            let e = per(field, v)?;
            check_each(&format!("motion.{field}"), &e, |x| x > 0.0, "> 0")?;
            Ok(e)
        };
        let vel = positive("max_vel_rad_s", &self.max_vel_rad_s)?;
        for j in 0..n {
            if vel[j] > ndo_speed[j] {
                return Err(ConfigError::OutOfRange {
                    field: format!("motion.max_vel_rad_s[{j}]"),
                    value: vel[j],
                    allowed: "<= ndo.max_joint_speed_rad_s (the speed the NDO gain bound of \
                              eq. 30 holds for)",
                });
            }
        }
        let acc = positive("max_acc_rad_s2", &self.max_acc_rad_s2)?;
        let jerk = positive("max_jerk_rad_s3", &self.max_jerk_rad_s3)?;
        let torque = if self.torque_limit_nm.is_empty() {
            drive_torque.to_vec()
        } else {
            positive("torque_limit_nm", &self.torque_limit_nm)?
        };
        let reserve = if self.torque_reserve_nm.is_empty() {
            vec![0.0; n]
        } else {
            let r = per("torque_reserve_nm", &self.torque_reserve_nm)?;
            check_each("motion.torque_reserve_nm", &r, |x| x >= 0.0, ">= 0")?;
            r
        };
        for j in 0..n {
            if reserve[j] >= torque[j] {
                return Err(ConfigError::OutOfRange {
                    field: format!("motion.torque_reserve_nm[{j}]"),
                    value: reserve[j],
                    allowed: "< the drive torque a plan may use (motion.torque_limit_nm)",
                });
            }
        }
        let path_tolerance = if self.path_tolerance_rad.is_empty() {
            vec![f64::INFINITY; n]
        } else {
            positive("path_tolerance_rad", &self.path_tolerance_rad)?
        };
        let goal_tolerance = positive("goal_tolerance_rad", &self.goal_tolerance_rad)?;
        check_scalar("motion.goal_time_s", self.goal_time_s, |x| x >= 0.0, ">= 0")?;
        check_scalar(
            "motion.schedule_step_s",
            self.schedule_step_s,
            |x| x >= 0.0,
            ">= 0 (0: fixed gains)",
        )?;
        Ok(Limits {
            soft_min,
            soft_max,
            vel,
            acc,
            jerk,
            torque,
            reserve,
            path_tolerance,
            goal_tolerance,
            goal_time: self.goal_time_s,
            ndo_speed: ndo_speed.to_vec(),
        })
    }
}

impl GoalSpec {
    /// Checks the goal's shape for an n-link arm (the planner checks what it asks for): a
    /// cancel has no waypoints, a move has some, each with n finite angles, times rising.
    pub fn check_shape(&self, n: usize, field: &str) -> Result<(), String> {
        if self.cancel {
            if !self.waypoints.is_empty() {
                return Err(format!("{field}: a cancel has no waypoints"));
            }
            return Ok(());
        }
        if self.waypoints.is_empty() {
            return Err(format!("{field}: no waypoints (and not a cancel)"));
        }
        if !self.at_s.is_finite() || self.at_s < 0.0 {
            return Err(format!("{field}.at_s = {}: must be >= 0", self.at_s));
        }
        let mut last_t = 0.0;
        for (i, w) in self.waypoints.iter().enumerate() {
            let wf = format!("{field}.waypoints[{i}]");
            if w.q_rad.len() != n || w.q_rad.iter().any(|q| !q.is_finite()) {
                return Err(format!(
                    "{wf}.q_rad: needs {n} finite angles, got {:?}",
                    w.q_rad
                ));
            }
            if let Some(v) = &w.vel_rad_s {
                if v.len() != n || v.iter().any(|x| !x.is_finite()) {
                    return Err(format!(
                        "{wf}.vel_rad_s: needs {n} finite speeds, got {v:?}"
                    ));
                }
            }
            if let Some(t) = w.t_s {
                if !t.is_finite() || t <= last_t {
                    return Err(format!(
                        "{wf}.t_s = {t}: must be finite and after the previous waypoint's \
                         time ({last_t} s)"
                    ));
                }
                last_t = t;
            }
        }
        Ok(())
    }
}

/// The name a live goal travels under on `arm/params` (`arm-move to`, `path`, `cancel`).
pub const GOAL_PARAM: &str = "motion.goal";

/// The text form of a goal, as a live change carries it (`arm-move`, `--param-script`):
/// `cancel`, or waypoints separated by `;`, each `q1,q2,…` with an optional `@t` (seconds
/// after the goal starts) and `~v1,v2,…` (its speed), e.g. `0.5,0.2@2;0,0`. Numbers are
/// written in Rust's shortest round-trip form, so both stages parse the same bits.
impl GoalSpec {
    /// The goal as text (`at_s` is not part of it: a live goal's cycle travels beside it).
    pub fn to_text(&self) -> String {
        if self.cancel {
            return "cancel".into();
        }
        let list = |v: &[f64]| {
            v.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(",")
        };
        self.waypoints
            .iter()
            .map(|w| {
                let mut s = list(&w.q_rad);
                if let Some(t) = w.t_s {
                    s.push_str(&format!("@{t}"));
                }
                if let Some(v) = &w.vel_rad_s {
                    s.push('~');
                    s.push_str(&list(v));
                }
                s
            })
            .collect::<Vec<_>>()
            .join(";")
    }

    /// Parses [`Self::to_text`]'s form; the reason names the part that is wrong.
    pub fn from_text(text: &str) -> Result<Self, String> {
        let text = text.trim();
        if text == "cancel" {
            return Ok(Self {
                at_s: 0.0,
                waypoints: Vec::new(),
                cancel: true,
            });
        }
        let numbers = |part: &str, what: &str| -> Result<Vec<f64>, String> {
            part.split(',')
                .map(|x| {
                    x.trim()
                        .parse::<f64>()
                        .map_err(|_| format!("{what} {x:?} of {part:?} is not a number"))
                })
                .collect()
        };
        let mut waypoints = Vec::new();
        for w in text.split(';').map(str::trim).filter(|w| !w.is_empty()) {
            let (rest, vel) = match w.split_once('~') {
                Some((r, v)) => (r, Some(numbers(v, "speed")?)),
                None => (w, None),
            };
            let (q, t) = match rest.split_once('@') {
                Some((q, t)) => {
                    let t = t
                        .trim()
                        .parse::<f64>()
                        .map_err(|_| format!("time {t:?} of waypoint {w:?} is not a number"))?;
                    (q, Some(t))
                }
                None => (rest, None),
            };
            waypoints.push(Waypoint {
                q_rad: numbers(q, "angle")?,
                t_s: t,
                vel_rad_s: vel,
            });
        }
        if waypoints.is_empty() {
            return Err(format!(
                "{text:?}: no waypoints (a goal is `q1,q2[@t][~v1,v2]` separated by `;`, or \
                 `cancel`)"
            ));
        }
        Ok(Self {
            at_s: 0.0,
            waypoints,
            cancel: false,
        })
    }
}

#[cfg(test)]
mod text_tests {
    use super::*;

    #[test]
    fn a_goal_survives_its_text_bit_for_bit_and_bad_text_is_named() {
        let g = GoalSpec {
            at_s: 0.0,
            waypoints: vec![
                Waypoint {
                    q_rad: vec![0.1 + 0.2, -1.0 / 3.0],
                    t_s: Some(2.5),
                    vel_rad_s: Some(vec![0.1, 0.0]),
                },
                Waypoint {
                    q_rad: vec![0.0, 1e-300],
                    t_s: None,
                    vel_rad_s: None,
                },
            ],
            cancel: false,
        };
        let text = g.to_text();
        assert_eq!(GoalSpec::from_text(&text).unwrap(), g, "{text}");
        let cancel = GoalSpec::from_text(" cancel ").unwrap();
        assert!(cancel.cancel && cancel.waypoints.is_empty());
        assert_eq!(cancel.to_text(), "cancel");
        for (bad, says) in [
            ("", "no waypoints"),
            ("0.5,x", "angle \"x\""),
            ("0.5,0.2@soon", "time \"soon\""),
            ("0.5,0.2~fast", "speed \"fast\""),
        ] {
            let e = GoalSpec::from_text(bad).unwrap_err();
            assert!(e.contains(says), "{bad:?}: {e}");
        }
    }
}
