//! The admissible window of the NDO gain c for one scenario at its loop rate.
//!
//! Lower end: the numerically tight bound of [`crate::bound::tight_bound`] (P of eq. 30
//! positive definite over the workspace and the speed box), which `Design::new` enforces; the
//! paper's sufficient bound (eq. 32 for n = 2, eq. 36 otherwise) is reported next to it.
//!
//! Upper end: the largest c for which the discrete loop of [`super::LoopModel`] has spectral
//! radius < 1, found per posture by a geometric scan upward from the lower end (steps of
//! 10 %) and bisection to 0.1 % at the *first* crossing (a loop that becomes stable again
//! above it is not looked for). The loop is linear only about one posture, and its stability
//! limit moves with the posture through M(q) (the NDO's S = M(M + dt c A)⁻¹ and the plant), so
//! the window is taken over a set of frozen postures ([`Postures`]): the set point alone (the
//! small-signal limit of the regulated arm, exact), the straight path in joint space from the
//! scenario's initial posture to the set point (default: what a run passes through), or a grid
//! over the whole workspace. Frozen-posture stability is a model of the transient, not a proof
//! (the posture changes while the loop runs), but it predicts what the nonlinear runs show.
//! It is why the estimator feeds f̂ to the observer at the measured posture
//! (`Estimator::at_op_point`): through the set point's E = M(q_op)⁻¹ alone, the paper loop
//! would be stable at the set point up to c ≈ 324 but at its initial posture q_2 = 1.5 rad only
//! up to c ≈ 89. With the posture taken into account the path window equals the set point's.

use serde::{Deserialize, Serialize};

use super::LoopBuilder;
use crate::config::Scenario;
use crate::design::Design;

/// The scan gives up above this gain (the window is then reported as open at the top).
pub const C_CAP: f64 = 1e5;

/// Smallest gain the scan starts from when the lower bound is 0 (n = 1).
const C_FLOOR: f64 = 1e-2;

/// Scan factor and bisection tolerance (relative).
const SCAN_STEP: f64 = 1.1;
const BISECT_TOL: f64 = 1e-3;

/// Share of the upper end that a running loop (a scenario file, a live change) may not use:
/// it accepts c up to `(1 − LIVE_MARGIN) · upper`. The upper end is the frozen-posture,
/// linearised loop's limit; the nonlinear arm (friction, saturation, quantisation, the posture
/// moving while the loop runs) departs from it by a few per cent (the simulation tests at 0.95
/// and 1.05 of the limit bracket it), and near the limit the loop's slowest mode decays so
/// slowly that an estimate rings for seconds. 10 % keeps the spectral radius clearly below 1.
pub const LIVE_MARGIN: f64 = 0.1;

/// Points of the path from the initial posture to the set point (segments).
const PATH_SEGMENTS: usize = 16;

/// Which frozen postures the upper end is taken over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Postures {
    /// The set point only: the small-signal limit of the regulated arm.
    SetPoint,
    /// The straight joint-space path from x0's link angles to the set point (17 postures).
    #[default]
    Path,
    /// A grid over the relative angles q_2..q_n (24 / 12 / 8 points per angle for n = 2 / 3 /
    /// 4, 6 beyond) plus the set point.
    Workspace,
}

/// The window of admissible c.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GainWindow {
    /// Tight lower bound (what the config check enforces).
    pub lower_tight: f64,
    /// The paper's sufficient lower bound (eq. 32 / 36).
    pub lower_paper: f64,
    /// Postures the upper end is taken over.
    pub postures: Postures,
    /// Number of postures checked.
    pub postures_checked: usize,
    /// Upper end at the set point alone (small-signal), None if open up to the cap.
    pub upper_at_set_point: Option<f64>,
    /// Upper end over all postures checked: the largest c stable at every one of them below
    /// the first crossing; None if the loop stays stable up to [`GainWindow::cap`] (or is
    /// unstable at the lower end already, see `stable_at_lower`).
    pub upper: Option<f64>,
    /// Smallest unstable c found above `upper` (within 0.1 %).
    pub first_unstable: Option<f64>,
    /// Link angles [rad] of the posture that sets `upper`.
    pub limiting_posture: Option<Vec<f64>>,
    /// Largest c scanned.
    pub cap: f64,
    /// Whether the loop is stable at the lower end at every posture (else the window is empty).
    pub stable_at_lower: bool,
    /// Largest spectral radius at the lower end over the postures.
    pub rho_at_lower: f64,
}

/// A gain as an error message shows it: plain, or in exponent form when a plain number would
/// run to hundreds of digits (`1e308`).
fn shown(c: f64) -> String {
    if c.abs() >= 1e9 {
        format!("{c:e}")
    } else {
        format!("{c}")
    }
}

/// Why a gain is outside the window.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainRejection {
    /// Not above the tight Lyapunov bound.
    #[error(
        "c = {c} is not above the tight lower bound {tight:.6} (P of eq. 30 is not positive \
         definite for some posture and speed within ndo.max_joint_speed_rad_s)"
    )]
    BelowBound {
        /// The gain.
        c: f64,
        /// The tight bound.
        tight: f64,
    },
    /// Above the loop's stability limit at this rate.
    #[error(
        "c = {c_shown} is above the loop's stability limit {upper:.6} at this loop rate (frozen \
         posture q_L = {posture:.3?} rad: the sampled loop diverges there)",
        c_shown = shown(*c)
    )]
    AboveLoopLimit {
        /// The gain.
        c: f64,
        /// Upper end of the window.
        upper: f64,
        /// Posture that sets the limit.
        posture: Vec<f64>,
    },
    /// Not a finite number.
    #[error("c = {c} is not a finite number")]
    NotFinite {
        /// The gain.
        c: f64,
    },
    /// Above the upper end less [`LIVE_MARGIN`] (a running loop's limit).
    #[error(
        "c = {c_shown} is outside the admissible window {lower:.4} < c <= {limit:.4}: the sampled \
         loop's stability limit at this rate is {upper:.4} (frozen posture q_L = \
         {posture:.3?} rad), less a {margin_pct:.0} % margin",
        c_shown = shown(*c)
    )]
    AboveMargin {
        /// The gain.
        c: f64,
        /// Lower end (tight bound).
        lower: f64,
        /// Largest c accepted.
        limit: f64,
        /// Upper end of the window.
        upper: f64,
        /// [`LIVE_MARGIN`] in per cent.
        margin_pct: f64,
        /// Posture that sets the limit.
        posture: Vec<f64>,
    },
    /// Above the scan cap of an open window: the loop was not checked there.
    #[error(
        "c = {c_shown} is outside the admissible window {lower:.4} < c <= {cap:.0} (the loop is \
         stable up to the scan cap {cap:.0}, which is as far as it was checked)",
        c_shown = shown(*c)
    )]
    AboveCap {
        /// The gain.
        c: f64,
        /// Lower end (tight bound).
        lower: f64,
        /// The scan cap.
        cap: f64,
    },
    /// The loop is unstable at c at the set point (the window is empty or c lies in an
    /// unstable pocket beyond the scan).
    #[error("the loop is unstable at c = {c} at the set point (spectral radius {rho:.6} >= 1)")]
    Unstable {
        /// The gain.
        c: f64,
        /// Spectral radius.
        rho: f64,
    },
}

impl GainWindow {
    /// The largest c a running loop accepts: the upper end less [`LIVE_MARGIN`], or the scan
    /// cap when the window is open at the top.
    pub fn live_limit(&self) -> f64 {
        self.upper.map_or(self.cap, |u| (1.0 - LIVE_MARGIN) * u)
    }

    /// The window a running loop accepts, in words: `lower < c <= limit`.
    pub fn live_text(&self) -> String {
        format!("{:.4} < c <= {:.4}", self.lower_tight, self.live_limit())
    }

    /// [`Self::check`] with the margin a running loop keeps: c finite, above the tight
    /// bound, at most [`Self::live_limit`], and the loop at the set point stable at c.
    pub fn check_live(&self, b: &LoopBuilder, c: f64) -> Result<(), GainRejection> {
        if !c.is_finite() {
            return Err(GainRejection::NotFinite { c });
        }
        if c <= self.lower_tight {
            return Err(GainRejection::BelowBound {
                c,
                tight: self.lower_tight,
            });
        }
        if !self.stable_at_lower {
            let rho = self.rho_at_lower;
            return Err(GainRejection::Unstable { c, rho });
        }
        let limit = self.live_limit();
        if c > limit {
            return Err(match (self.upper, &self.limiting_posture) {
                (Some(upper), Some(posture)) => GainRejection::AboveMargin {
                    c,
                    lower: self.lower_tight,
                    limit,
                    upper,
                    margin_pct: 100.0 * LIVE_MARGIN,
                    posture: posture.clone(),
                },
                _ => GainRejection::AboveCap {
                    c,
                    lower: self.lower_tight,
                    cap: self.cap,
                },
            });
        }
        self.check(b, c)
    }
}

/// The frozen postures (link angles) of a posture set.
pub fn posture_set(s: &Scenario, d: &Design, which: Postures) -> Vec<Vec<f64>> {
    let n = d.n;
    let q_op = d.x_op[..n].to_vec();
    match which {
        Postures::SetPoint => vec![q_op],
        Postures::Path => {
            let q0 = &s.x0[..n];
            if q0 == q_op.as_slice() {
                return vec![q_op];
            }
            (0..=PATH_SEGMENTS)
                .map(|i| {
                    let l = i as f64 / PATH_SEGMENTS as f64;
                    (0..n).map(|j| q_op[j] + l * (q0[j] - q_op[j])).collect()
                })
                .collect()
        }
        Postures::Workspace => {
            let per_axis: usize = match n {
                0..=2 => 24,
                3 => 12,
                4 => 8,
                _ => 6,
            };
            let axes = n.saturating_sub(1);
            let step = std::f64::consts::TAU / per_axis as f64;
            let mut out = vec![q_op.clone()];
            for idx in 0..per_axis.pow(axes as u32) {
                let mut q = q_op.clone();
                let mut rest = idx;
                for a in 0..axes {
                    q[a + 1] = -std::f64::consts::PI + step * (rest % per_axis) as f64;
                    rest /= per_axis;
                }
                out.push(q);
            }
            out
        }
    }
}

/// First crossing of ρ(c) = 1 above `start`, scanned up to `limit`: (largest stable, smallest
/// unstable), bisected to [`BISECT_TOL`]; None if stable up to `limit`.
fn first_crossing(rho: impl Fn(f64) -> f64, start: f64, limit: f64) -> Option<(f64, f64)> {
    let mut lo = start;
    let mut hi = loop {
        let next = (lo * SCAN_STEP).min(limit);
        // NaN (eigensolver failure) counts as unstable.
        let stable = rho(next) < 1.0;
        if !stable {
            break next;
        }
        if next >= limit {
            return None;
        }
        lo = next;
    };
    while hi / lo - 1.0 > BISECT_TOL {
        let mid = (lo * hi).sqrt();
        let stable = rho(mid) < 1.0;
        if stable {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some((lo, hi))
}

impl GainWindow {
    /// The lower end (where scans start).
    pub fn lower(&self) -> f64 {
        if self.lower_tight > 0.0 {
            self.lower_tight
        } else {
            C_FLOOR
        }
    }

    /// Checks a gain against the window; `b` is the loop at the set point, evaluated at `c`
    /// itself so that a c beyond a capped scan is caught too.
    pub fn check(&self, b: &LoopBuilder, c: f64) -> Result<(), GainRejection> {
        // Design::new refuses c <= tight; NaN is refused too.
        let above = c > self.lower_tight;
        if !above {
            return Err(GainRejection::BelowBound {
                c,
                tight: self.lower_tight,
            });
        }
        if let (Some(upper), Some(posture)) = (self.upper, &self.limiting_posture) {
            if c > upper {
                return Err(GainRejection::AboveLoopLimit {
                    c,
                    upper,
                    posture: posture.clone(),
                });
            }
        }
        let rho = b.at(c).spectral_radius();
        let stable = rho < 1.0;
        if !stable {
            return Err(GainRejection::Unstable { c, rho });
        }
        Ok(())
    }
}

/// The window of scenario `s` with design `d` over the postures `which`.
pub fn gain_window(s: &Scenario, d: &Design, which: Postures) -> GainWindow {
    gain_window_up_to(s, d, which, C_CAP)
}

/// [`gain_window`] with the scan stopped at `cap` (at most [`C_CAP`]): a crossing below it is
/// found exactly as by the full scan; none means the loop is stable up to `cap` (`upper`
/// None, `cap` = `cap`). Enough to tell whether one c is admissible, at a fraction of the
/// work for a c far below the upper end.
pub fn gain_window_up_to(s: &Scenario, d: &Design, which: Postures, cap: f64) -> GainWindow {
    let cap = cap.min(C_CAP);
    let mut w = GainWindow {
        lower_tight: d.ndo_c_bound_tight,
        lower_paper: d.ndo_c_bound_paper,
        postures: which,
        postures_checked: 0,
        upper_at_set_point: None,
        upper: None,
        first_unstable: None,
        limiting_posture: None,
        cap,
        stable_at_lower: true,
        rho_at_lower: 0.0,
    };
    let start = w.lower();
    // The set point is always the first posture of the set.
    for (i, q) in posture_set(s, d, which).into_iter().enumerate() {
        let b = LoopBuilder::frozen(s, d, s.ndo.compensation, &q);
        let rho = |c: f64| b.at(c).spectral_radius();
        let r0 = rho(start);
        w.postures_checked += 1;
        w.rho_at_lower = if r0.is_nan() {
            r0
        } else {
            w.rho_at_lower.max(r0)
        };
        let stable = r0 < 1.0;
        if !stable {
            w.stable_at_lower = false;
            w.upper = None;
            w.first_unstable = None;
            w.limiting_posture = Some(q);
            return w;
        }
        // Only a crossing below the current limit can lower it.
        let limit = w.first_unstable.unwrap_or(cap);
        let crossing = first_crossing(rho, start, limit);
        if i == 0 {
            w.upper_at_set_point = crossing.map(|(lo, _)| lo);
        }
        if let Some((lo, hi)) = crossing {
            if w.upper.is_none_or(|u| lo < u) {
                w.upper = Some(lo);
                w.first_unstable = Some(hi);
                w.limiting_posture = Some(q);
            }
        }
    }
    w
}
