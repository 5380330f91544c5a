//! Disturbance profiles f_dis,1 (links) and f_dis,2 (motors) of eq. (1), as functions of time.
//!
//! Each channel is a sum of [`DisturbanceTerm`]s. Evaluation is allocation-free: the terms are
//! stored once in a flat list tagged with their channel.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;
use shared_types::MAX_LINKS;

/// One additive term of a channel's disturbance [N m]; `t` is the simulation time [s].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum DisturbanceTerm {
    /// `value`.
    Constant {
        /// Level [N m].
        value: f64,
    },
    /// `0` before `time_s`, `value` from `time_s` on.
    Step {
        /// Switching time [s].
        time_s: f64,
        /// Level after the step [N m].
        value: f64,
    },
    /// `offset + amplitude * sin(omega * t + phase)`.
    Sine {
        /// Amplitude [N m].
        amplitude: f64,
        /// Angular frequency [rad/s].
        omega_rad_s: f64,
        /// Phase [rad].
        #[serde(default)]
        phase_rad: f64,
        /// Offset [N m].
        #[serde(default)]
        offset: f64,
    },
    /// `+amplitude` on `[0, period/2)`, `-amplitude` on `[period/2, period)`, repeating.
    Square {
        /// Amplitude [N m].
        amplitude: f64,
        /// Period [s].
        period_s: f64,
    },
    /// Linear chirp `amplitude * sin(w0 t + (w1 - w0) t^2 / (2 T))` for `t < T`, then the
    /// frequency stays at `w1`.
    Chirp {
        /// Amplitude [N m].
        amplitude: f64,
        /// Start angular frequency [rad/s].
        omega0_rad_s: f64,
        /// End angular frequency [rad/s].
        omega1_rad_s: f64,
        /// Sweep duration T [s].
        duration_s: f64,
    },
}

impl DisturbanceTerm {
    /// Value of the term at time `t` [s].
    #[inline]
    pub fn eval(&self, t: f64) -> f64 {
        match *self {
            Self::Constant { value } => value,
            Self::Step { time_s, value } => {
                if t >= time_s {
                    value
                } else {
                    0.0
                }
            }
            Self::Sine {
                amplitude,
                omega_rad_s,
                phase_rad,
                offset,
            } => offset + amplitude * (omega_rad_s * t + phase_rad).sin(),
            Self::Square {
                amplitude,
                period_s,
            } => {
                let phase = t.rem_euclid(period_s);
                if phase < 0.5 * period_s {
                    amplitude
                } else {
                    -amplitude
                }
            }
            Self::Chirp {
                amplitude,
                omega0_rad_s,
                omega1_rad_s,
                duration_s,
            } => {
                let k = (omega1_rad_s - omega0_rad_s) / duration_s;
                let phase = if t < duration_s {
                    omega0_rad_s * t + 0.5 * k * t * t
                } else {
                    let end = omega0_rad_s * duration_s + 0.5 * k * duration_s * duration_s;
                    end + omega1_rad_s * (t - duration_s)
                };
                amplitude * phase.sin()
            }
        }
    }

    /// Checks the term's numbers; `field` is its path for the error message.
    pub fn validate(&self, field: &str) -> Result<(), ConfigError> {
        let bad = |name: &str, value: f64, allowed: &'static str| ConfigError::OutOfRange {
            field: format!("{field}.{name}"),
            value,
            allowed,
        };
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(bad(name, v, "finite"))
            }
        };
        match *self {
            Self::Constant { value } => finite("value", value),
            Self::Step { time_s, value } => {
                finite("time_s", time_s)?;
                finite("value", value)
            }
            Self::Sine {
                amplitude,
                omega_rad_s,
                phase_rad,
                offset,
            } => {
                finite("amplitude", amplitude)?;
                finite("omega_rad_s", omega_rad_s)?;
                finite("phase_rad", phase_rad)?;
                finite("offset", offset)
            }
            Self::Square {
                amplitude,
                period_s,
            } => {
                finite("amplitude", amplitude)?;
                if !(period_s.is_finite() && period_s > 0.0) {
                    return Err(bad("period_s", period_s, "> 0"));
                }
                Ok(())
            }
            Self::Chirp {
                amplitude,
                omega0_rad_s,
                omega1_rad_s,
                duration_s,
            } => {
                finite("amplitude", amplitude)?;
                finite("omega0_rad_s", omega0_rad_s)?;
                finite("omega1_rad_s", omega1_rad_s)?;
                if !(duration_s.is_finite() && duration_s > 0.0) {
                    return Err(bad("duration_s", duration_s, "> 0"));
                }
                Ok(())
            }
        }
    }
}

/// All disturbance channels of one arm: 2n sums of terms.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    n: usize,
    /// (channel index 0..2n, term); channels 0..n are links, n..2n motors.
    terms: Vec<(usize, DisturbanceTerm)>,
}

impl Profile {
    /// Builds the profile; `link` and `motor` hold n lists each, or are empty (no disturbance).
    pub fn new(n: usize, link: &[Vec<DisturbanceTerm>], motor: &[Vec<DisturbanceTerm>]) -> Self {
        let mut terms = Vec::new();
        for (i, list) in link.iter().enumerate().take(n) {
            terms.extend(list.iter().map(|t| (i, *t)));
        }
        for (i, list) in motor.iter().enumerate().take(n) {
            terms.extend(list.iter().map(|t| (n + i, *t)));
        }
        Self { n, terms }
    }

    /// No disturbance at all.
    pub fn none(n: usize) -> Self {
        Self {
            n,
            terms: Vec::new(),
        }
    }

    /// Writes f_dis(t) = [f_dis,1; f_dis,2] (2n entries) into `out[..2n]`.
    #[inline]
    pub fn eval_into(&self, t: f64, out: &mut [f64; 2 * MAX_LINKS]) {
        out[..2 * self.n].fill(0.0);
        for (ch, term) in &self.terms {
            out[*ch] += term.eval(t);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_wave_is_plus_on_first_half_period() {
        let s = DisturbanceTerm::Square {
            amplitude: 3.0,
            period_s: 4.0,
        };
        assert_eq!(s.eval(0.0), 3.0);
        assert_eq!(s.eval(1.999), 3.0);
        assert_eq!(s.eval(2.0), -3.0);
        assert_eq!(s.eval(3.9), -3.0);
        assert_eq!(s.eval(4.0), 3.0);
    }

    #[test]
    fn step_switches_at_its_time() {
        let s = DisturbanceTerm::Step {
            time_s: 2.0,
            value: 8.0,
        };
        assert_eq!(s.eval(1.999), 0.0);
        assert_eq!(s.eval(2.0), 8.0);
    }

    #[test]
    fn chirp_instantaneous_frequency_sweeps_linearly() {
        let c = DisturbanceTerm::Chirp {
            amplitude: 1.0,
            omega0_rad_s: 1.0,
            omega1_rad_s: 11.0,
            duration_s: 10.0,
        };
        // phase(t) = t + 0.5 t^2 for t < 10; check against asin-free closed form.
        for &t in &[0.3f64, 2.0, 7.5] {
            let expected = (t + 0.5 * t * t).sin();
            assert!((c.eval(t) - expected).abs() < 1e-12);
        }
        // after the sweep the phase grows at omega1
        let p10 = 10.0 + 50.0;
        assert!((c.eval(12.0) - (p10 + 22.0f64).sin()).abs() < 1e-12);
    }

    #[test]
    fn profile_sums_terms_per_channel() {
        let link = vec![
            vec![
                DisturbanceTerm::Constant { value: 10.0 },
                DisturbanceTerm::Sine {
                    amplitude: 5.0,
                    omega_rad_s: 2.0,
                    phase_rad: 0.0,
                    offset: 0.0,
                },
            ],
            vec![],
        ];
        let p = Profile::new(2, &link, &[]);
        let mut f = [0.0; 2 * MAX_LINKS];
        p.eval_into(0.7, &mut f);
        assert!((f[0] - (10.0 + 5.0 * (1.4f64).sin())).abs() < 1e-12);
        assert_eq!(&f[1..4], &[0.0, 0.0, 0.0]);
    }
}
