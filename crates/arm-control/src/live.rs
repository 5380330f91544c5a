//! Live parameters: the values a user may change while the loop runs (`arm-param set`), as
//! changes of the [`Scenario`] they came from.
//!
//! A change is validated as the config file is: the changed scenario goes through
//! [`Scenario::validate`] (ranges, the number of links) and a full [`Design::new`] (the NDO
//! gain bound of eq. 30-36, a stabilising LQR and observer about the new operating point); a
//! new setpoint must also lie inside `safety.position_limit_rad`. The resulting gain must also
//! lie inside the admissible window of the sampled loop that the design tool computes
//! ([`window_check`]: finite, above the tight bound, at most the loop's stability limit less
//! [`crate::tuning::LIVE_MARGIN`]); a scenario file is checked the same way
//! ([`scenario_window`]). What the loop then swaps in is built from that design, off the loop.
//!
//! | name | value | who uses it |
//! |---|---|---|
//! | `ndo.c` | gain c of eq. (20), above the tight bound | estimator (NDO) |
//! | `ndo.compensation` | `on` / `off` (eq. 19) | controller |
//! | `lqr.setpoint_rad` | n link angles, comma-separated | controller (LQR) and estimator (observer about the operating point) |

use crate::config::{ConfigError, Scenario};
use crate::design::{Design, DesignError};
use crate::tuning::{
    gain_window, gain_window_up_to, GainRejection, GainWindow, LoopBuilder, Postures, LIVE_MARGIN,
};

/// The live parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LiveParam {
    /// NDO gain c.
    NdoC,
    /// NDO compensation on/off.
    NdoCompensation,
    /// LQR setpoint (link angles).
    LqrSetpoint,
}

/// Every live parameter, in listing order.
pub const LIVE_PARAMS: [LiveParam; 3] = [
    LiveParam::NdoC,
    LiveParam::NdoCompensation,
    LiveParam::LqrSetpoint,
];

/// Why a change was refused.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// No such live parameter.
    #[error("{name:?} is not a live parameter (live: ndo.c, ndo.compensation, lqr.setpoint_rad)")]
    Unknown {
        /// The name given.
        name: String,
    },
    /// The value does not parse.
    #[error("{name} = {value:?}: expected {expected}")]
    BadValue {
        /// The parameter.
        name: &'static str,
        /// The value given.
        value: String,
        /// What it should look like.
        expected: String,
    },
    /// The changed scenario breaks a config rule.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The changed scenario cannot be designed (the gain bound, an unstable design).
    #[error(transparent)]
    Design(#[from] DesignError),
    /// The gain is outside the admissible window of the sampled loop.
    #[error("ndo.c: {0}")]
    Window(#[from] GainRejection),
}

/// The admissible window of `s` with its design `d` (over the path from x(0) to the set
/// point, as `arm-design` computes it by default) and whether `s.ndo.c` is inside it with the
/// margin a running loop keeps ([`GainWindow::check_live`]). A c below the tight bound passes
/// here when `ndo.allow_gain_below_bound` is set (the design warns about it). Design-time
/// code: it allocates, and runs off the loop.
///
/// The scan stops at c / (1 − margin): a crossing below it is found exactly (and refuses c),
/// none means c is admissible; the window returned is then open at that point (use
/// [`crate::tuning::gain_window`] for the whole of it).
pub fn window_check(s: &Scenario, d: &Design) -> Result<GainWindow, GainRejection> {
    let c = s.ndo.c;
    if !c.is_finite() {
        return Err(GainRejection::NotFinite { c });
    }
    let scan = (c / (1.0 - LIVE_MARGIN)).max(d.ndo_c_bound_tight.max(1e-2) * 1.2);
    let mut w = gain_window_up_to(s, d, Postures::Path, scan);
    let b = LoopBuilder::new(s, d);
    if w.upper.is_some() {
        // A refusal names the window as `arm-design` reports it: the whole scan (its last
        // step, and so the bisection, differs from a scan stopped early).
        w = gain_window(s, d, Postures::Path);
    }
    match w.check_live(&b, s.ndo.c) {
        Err(GainRejection::BelowBound { .. }) if s.ndo.allow_gain_below_bound => Ok(w),
        Err(e) => Err(e),
        Ok(()) => Ok(w),
    }
}

/// A scenario file's gain against the window: `Ok(None)` inside, `Ok(Some(warning))` outside
/// with `ndo.allow_gain_outside_window = true`, else `Err` with the window and the way out.
pub fn scenario_window(s: &Scenario, d: &Design) -> Result<Option<String>, String> {
    match window_check(s, d) {
        Ok(_) => Ok(None),
        Err(e) if s.ndo.allow_gain_outside_window => Ok(Some(format!(
            "ndo.c: {e}; run anyway because ndo.allow_gain_outside_window = true (the loop may \
             ring, limit-cycle or diverge)"
        ))),
        Err(e) => Err(format!(
            "ndo.c: {e}; choose a c inside it (scripts/design.sh), or set \
             ndo.allow_gain_outside_window = true to run it anyway"
        )),
    }
}

/// An accepted change: the scenario and design with it, and what it changed.
#[derive(Debug, Clone)]
pub struct Change {
    /// The parameter.
    pub param: LiveParam,
    /// The scenario with the change.
    pub scenario: Scenario,
    /// Its design.
    pub design: Design,
    /// The value before, as [`LiveParam::get`] writes it.
    pub previous: String,
    /// The new value, written the same way.
    pub value: String,
}

impl LiveParam {
    /// Its name, as `arm-param` spells it.
    pub const fn name(self) -> &'static str {
        match self {
            Self::NdoC => "ndo.c",
            Self::NdoCompensation => "ndo.compensation",
            Self::LqrSetpoint => "lqr.setpoint_rad",
        }
    }

    /// The parameter called `name`.
    pub fn parse(name: &str) -> Result<Self, LiveError> {
        LIVE_PARAMS
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| LiveError::Unknown { name: name.into() })
    }

    /// Its value in `s`, as text (`10`, `on`, `0.2,0`).
    pub fn get(self, s: &Scenario) -> String {
        match self {
            Self::NdoC => s.ndo.c.to_string(),
            Self::NdoCompensation => if s.ndo.compensation { "on" } else { "off" }.into(),
            Self::LqrSetpoint => s
                .setpoint()
                .iter()
                .map(f64::to_string)
                .collect::<Vec<_>>()
                .join(","),
        }
    }

    fn bad(self, value: &str, expected: impl Into<String>) -> LiveError {
        LiveError::BadValue {
            name: self.name(),
            value: value.into(),
            expected: expected.into(),
        }
    }

    /// `s` with this parameter set to `value` (not yet validated).
    fn set(self, s: &Scenario, value: &str) -> Result<Scenario, LiveError> {
        let v = value.trim();
        let mut out = s.clone();
        match self {
            Self::NdoC => {
                out.ndo.c = v.parse().map_err(|_| self.bad(value, "a number"))?;
            }
            Self::NdoCompensation => {
                out.ndo.compensation = match v {
                    "on" | "true" => true,
                    "off" | "false" => false,
                    _ => return Err(self.bad(value, "on or off")),
                };
            }
            Self::LqrSetpoint => {
                let q = parse_angles(v).ok_or_else(|| {
                    self.bad(value, format!("{} comma-separated numbers [rad]", s.n()))
                })?;
                out.lqr.setpoint_rad = Some(q);
            }
        }
        Ok(out)
    }

    /// Validates `name = value` on `s` as the config file is validated, and designs the result.
    pub fn change(s: &Scenario, name: &str, value: &str) -> Result<Change, LiveError> {
        let param = Self::parse(name)?;
        if param == Self::LqrSetpoint && s.motion.is_some() {
            // The motion's reference starts from the set point and holds its own goals; a
            // step of the set point under it would jump the reference.
            return Err(LiveError::BadValue {
                name: param.name(),
                value: value.into(),
                expected: "no live change while the scenario has [motion]: give the arm a \
                           goal instead"
                    .into(),
            });
        }
        let scenario = param.set(s, value)?;
        scenario.validate()?;
        // A config file may regulate beyond the limits on purpose (the driver's
        // position-limit test does); a live change that would drive a running arm into its
        // safety stop is refused.
        if param == Self::LqrSetpoint {
            let limits = scenario.position_limit();
            for (i, (q, lim)) in scenario.setpoint().iter().zip(&limits).enumerate() {
                if q.abs() >= *lim {
                    return Err(LiveError::Config(ConfigError::OutOfRange {
                        field: format!("lqr.setpoint_rad[{i}]"),
                        value: *q,
                        allowed: "inside safety.position_limit_rad",
                    }));
                }
            }
        }
        let design = Design::new(&scenario)?;
        // A new gain is always checked; another change is too, since it moves the window
        // (the set point, the compensation), unless the scenario runs outside it on purpose.
        if param == Self::NdoC || !scenario.ndo.allow_gain_outside_window {
            window_check(&scenario, &design)?;
        }
        Ok(Change {
            param,
            previous: param.get(s),
            value: param.get(&scenario),
            scenario,
            design,
        })
    }
}

/// A setpoint's text (`0.2,0`, as [`LiveParam::get`] writes it and `arm-param` takes it) as
/// link angles; `None` if any part is not a number.
pub fn parse_angles(text: &str) -> Option<Vec<f64>> {
    text.split(',').map(|x| x.trim().parse().ok()).collect()
}

/// Every live parameter's value in `s`, `name = value` per line, with the gain bounds of `d`.
pub fn listing(s: &Scenario, d: &Design) -> String {
    let mut out = String::new();
    for p in LIVE_PARAMS {
        out.push_str(&format!("{} = {}", p.name(), p.get(s)));
        if p == LiveParam::NdoC {
            out.push_str(&format!(
                "  (must exceed the tight bound {:.4}; the paper's bound is {:.4})",
                d.ndo_c_bound_tight, d.ndo_c_bound_paper
            ));
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_valid_change_is_designed_and_says_what_it_changed() {
        let s = Scenario::paper_two_link();
        let c = LiveParam::change(&s, "ndo.c", " 30 ").unwrap();
        assert_eq!((c.previous.as_str(), c.value.as_str()), ("10", "30"));
        assert_eq!(c.design.ndo_c, 30.0);
        assert_eq!(c.scenario.ndo.c, 30.0);
        let c = LiveParam::change(&c.scenario, "ndo.compensation", "off").unwrap();
        assert_eq!((c.previous.as_str(), c.value.as_str()), ("on", "off"));
        assert!(!c.scenario.ndo.compensation);
        assert_eq!(c.scenario.ndo.c, 30.0, "changes chain");
        let c = LiveParam::change(&s, "lqr.setpoint_rad", "0.2, 0.3").unwrap();
        assert_eq!((c.previous.as_str(), c.value.as_str()), ("0,0", "0.2,0.3"));
        // A new operating point: the design is linearised about it (the planar arm's
        // dynamics depend on the relative angle q_L2 only, so it is the one that matters).
        assert_eq!((c.design.x_op[0], c.design.x_op[1]), (0.2, 0.3));
        let plain = Design::new(&s).unwrap();
        assert_ne!(c.design.lqr_gain, plain.lqr_gain, "a new LQR about q_op");
    }

    #[test]
    fn a_change_is_refused_by_the_config_rules_with_the_reason() {
        let s = Scenario::paper_two_link();
        let why =
            |name: &str, value: &str| LiveParam::change(&s, name, value).unwrap_err().to_string();
        assert!(
            why("ndo.c", "3").contains("below the tight stability bound"),
            "{}",
            why("ndo.c", "3")
        );
        assert!(
            why("ndo.c", "-1").contains("ndo.c = -1"),
            "{}",
            why("ndo.c", "-1")
        );
        assert!(why("ndo.c", "fast").contains("expected a number"));
        assert!(
            why("ndo.c", "NaN").contains("ndo.c"),
            "{}",
            why("ndo.c", "NaN")
        );
        assert!(why("ndo.compensation", "maybe").contains("on or off"));
        let n = why("lqr.setpoint_rad", "0.2");
        assert!(
            n.contains("lqr.setpoint_rad has 1 entries but arm.n_links = 2"),
            "{n}"
        );
        let lim = why("lqr.setpoint_rad", "7,0");
        assert!(lim.contains("inside safety.position_limit_rad"), "{lim}");
        assert!(why("lqr.setpoint_rad", "a,b").contains("2 comma-separated numbers"));
        assert!(why("lqr.q_diag", "1").contains("not a live parameter"));
        for big in ["1e308", "1e20"] {
            let e = why("ndo.c", big);
            assert!(
                e.contains("outside the admissible window 4.0000 < c <="),
                "{e}"
            );
        }
        assert!(why("ndo.c", "inf").contains("ndo.c = inf"));
    }

    #[test]
    fn a_gain_above_the_window_less_the_margin_is_refused_and_just_below_accepted() {
        let mut s = Scenario::paper_two_link();
        s.observer.use_disturbance_estimate = true;
        let d = Design::new(&s).unwrap();
        assert!(
            window_check(&s, &d).unwrap().upper.is_none(),
            "c = 10: scanned to 11.1"
        );
        let w = gain_window(&s, &d, Postures::Path);
        let upper = w.upper.unwrap();
        let limit = w.live_limit();
        assert!((limit - 0.9 * upper).abs() < 1e-9, "{limit} {upper}");
        let ok = LiveParam::change(&s, "ndo.c", &format!("{}", 0.99 * limit));
        assert!(ok.is_ok(), "{ok:?}");
        let e = LiveParam::change(&s, "ndo.c", &format!("{}", 1.01 * limit))
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("<= {limit:.4}")), "{e}");
        assert!(e.contains("10 % margin"), "{e}");
        // A scenario file: refused, or a warning with the flag.
        s.ndo.c = 1.01 * limit;
        let d = Design::new(&s).unwrap();
        let e = scenario_window(&s, &d).unwrap_err();
        assert!(e.contains("allow_gain_outside_window"), "{e}");
        s.ndo.allow_gain_outside_window = true;
        let w = scenario_window(&s, &d).unwrap().unwrap();
        assert!(w.contains("run anyway"), "{w}");
    }

    #[test]
    fn the_listing_names_every_parameter_and_the_bound() {
        let s = Scenario::paper_two_link();
        let d = Design::new(&s).unwrap();
        let l = listing(&s, &d);
        assert!(
            l.starts_with("ndo.c = 10  (must exceed the tight bound 4.0000"),
            "{l}"
        );
        assert!(l.contains("ndo.compensation = on\n"));
        assert!(l.contains("lqr.setpoint_rad = 0,0\n"));
    }
}
