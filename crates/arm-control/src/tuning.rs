//! Choosing the NDO gain c: the maths behind the design tool (`arm-design`, issue 12).
//!
//! The paper gives only a lower bound on c (eq. 32/36, from the Lyapunov function of eq. 25-30);
//! a real loop also has an upper end, because the NDO's estimate is fed back (eq. 19) through a
//! sampled state observer and a sampled plant. This module answers, for one scenario:
//!
//! * [`loop_model`]: the whole discrete control cycle (plant, state observer, NDO, LQR,
//!   compensation, actuator) linearised about the operating point, as one LTI system in the
//!   loop period;
//! * [`window`]: the admissible window of c, lower end from the bounds of [`crate::bound`],
//!   upper end from the loop model's spectral radius;
//! * [`workspace`]: the eigenvalues of the NDO's continuous error dynamics `c A M⁻¹(q)` over the
//!   workspace, and the motor channels' `c / J_i`;
//! * [`response`]: the estimation frequency response `f → f̂` of every channel and its −3 dB
//!   bandwidth, in the loop and for the NDO alone;
//! * [`noise`]: how much measurement noise (encoder quantisation and noise) each gain lets
//!   through to f̂, from a discrete Lyapunov equation;
//! * [`Poles`] of the LQR, the state observer and the discrete loop, and [`propose_c`], the
//!   smallest admissible c reaching a target bandwidth.
//!
//! Everything here is design-time code: it allocates and uses faer, never runs in the cycle.

pub mod loop_model;
pub mod noise;
pub mod response;
pub mod window;
pub mod workspace;

use faer::Mat;
use serde::{Deserialize, Serialize};

use crate::design::Design;
use crate::linalg;

pub use loop_model::{LinearTrace, LoopBuilder, LoopLayout, LoopModel};
pub use noise::{dlyap, measurement_variance, NoiseRow};
pub use response::{
    bandwidth, frequency_grid, loop_response, standalone_response, ChannelResponse,
    FrequencyResponse,
};
pub use window::{
    gain_window, gain_window_up_to, posture_set, GainRejection, GainWindow, Postures, C_CAP,
    LIVE_MARGIN,
};
pub use workspace::{link_error_eigenvalues, ndo_error_eigenvalues, NdoEigenRange};

/// Per-link values of a (validated) per-link list: empty = 0 for every link, 1 value = all.
fn per_link(v: &[f64], n: usize) -> Vec<f64> {
    match v.len() {
        0 => vec![0.0; n],
        1 => vec![v[0]; n],
        _ => (0..n).map(|i| v.get(i).copied().unwrap_or(0.0)).collect(),
    }
}

/// A complex number (eigenvalue or pole), serialisable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Complex {
    /// Real part.
    pub re: f64,
    /// Imaginary part.
    pub im: f64,
}

impl Complex {
    /// |z|.
    pub fn abs(&self) -> f64 {
        self.re.hypot(self.im)
    }
}

/// Eigenvalues of `m` as [`Complex`], sorted by real part then imaginary part.
pub fn eig(m: &Mat<f64>) -> Vec<Complex> {
    let mut ev: Vec<Complex> = linalg::eigenvalues(m.as_ref())
        .into_iter()
        .map(|(re, im)| Complex { re, im })
        .collect();
    ev.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
    ev
}

/// Channel names in f order: "link 1".."link n", "motor 1".."motor n".
pub fn channel_names(n: usize) -> Vec<String> {
    (0..2 * n)
        .map(|ch| {
            if ch < n {
                format!("link {}", ch + 1)
            } else {
                format!("motor {}", ch - n + 1)
            }
        })
        .collect()
}

/// Poles of the designed parts and of the whole loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Poles {
    /// Continuous LQR closed loop, eig(A − B_τ K) [rad/s] (nominal model, eq. 45-48).
    pub lqr: Vec<Complex>,
    /// Continuous state observer, eig(A − L C) [rad/s] (eq. 49-51).
    pub observer: Vec<Complex>,
    /// Discrete loop at the loop rate (all states of [`LoopModel`]).
    pub loop_discrete: Vec<Complex>,
    /// Largest |λ| of the discrete loop (< 1: stable).
    pub loop_spectral_radius: f64,
}

/// The poles of a design and of one loop model.
pub fn poles(d: &Design, m: &LoopModel) -> Poles {
    let n = d.n;
    let gear = d.model.gear_ratio();
    // B_τ = B_u N: the LQR gain maps to motor torques (see crate::design).
    let b_tau = Mat::<f64>::from_fn(4 * n, n, |r, c| d.B_u[(r, c)] * gear[c]);
    let lqr = &d.A - &b_tau * &d.lqr_gain;
    let c_meas = Mat::<f64>::from_fn(2 * n, 4 * n, |r, c| f64::from(u8::from(r == c)));
    let obs = &d.A - &d.observer_gain * &c_meas;
    let loop_discrete = eig(&m.a);
    let loop_spectral_radius = loop_discrete
        .iter()
        .map(Complex::abs)
        .fold(
            0.0,
            |a: f64, b| if b.is_nan() { f64::NAN } else { a.max(b) },
        );
    Poles {
        lqr: eig(&lqr),
        observer: eig(&obs),
        loop_discrete,
        loop_spectral_radius,
    }
}

/// Why a gain could not be proposed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TuningError {
    /// The target is not a positive finite number.
    #[error("target bandwidth {0} rad/s must be positive and finite")]
    BadTarget(f64),
    /// No c in the window is stable (the loop is unstable at the lower end already).
    #[error("the loop is unstable at the lower end of the window (c = {lower}): no admissible c")]
    EmptyWindow {
        /// Lower end of the window.
        lower: f64,
    },
    /// Reaching the target needs a c above the window's upper end.
    #[error(
        "a bandwidth of {target} rad/s needs c > {upper} (the loop's stability limit at this \
         rate; best reachable: {reachable:.4} rad/s at c = {upper}); raise the loop rate, or \
         lower the target"
    )]
    TargetAboveWindow {
        /// Requested bandwidth [rad/s].
        target: f64,
        /// Upper end of the window.
        upper: f64,
        /// Bandwidth at the upper end [rad/s].
        reachable: f64,
    },
}

/// What a proposed c is based on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Basis {
    /// The slowest link channel's −3 dB bandwidth of f → f̂ in the loop at the operating point.
    #[default]
    LoopBandwidth,
    /// The slowest eigenvalue (real part) of `c A M⁻¹(q)` over the whole workspace: the
    /// continuous NDO alone, worst posture.
    WorkspaceEigenvalue,
}

/// A proposed gain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Proposal {
    /// Requested bandwidth [rad/s].
    pub target_rad_s: f64,
    /// What the bandwidth means.
    pub basis: Basis,
    /// The smallest admissible c reaching the target (to ~0.1 %).
    pub c: f64,
    /// The bandwidth reached at `c` [rad/s] (≥ target unless c is the window's lower end,
    /// where it may be larger).
    pub achieved_rad_s: f64,
}

/// The slowest link channel's loop bandwidth at gain `c` [rad/s]; a channel that never drops
/// 3 dB below its DC gain up to the Nyquist frequency counts as the Nyquist frequency. NaN if
/// the loop is unstable at `c`.
pub fn slowest_link_bandwidth(b: &LoopBuilder, c: f64) -> f64 {
    let m = b.at(c);
    if !m.is_stable() {
        return f64::NAN;
    }
    let nyquist = std::f64::consts::PI / m.dt;
    (0..m.n)
        .map(|ch| bandwidth(&m, ch).unwrap_or(nyquist))
        .fold(f64::INFINITY, f64::min)
}

/// The smallest c in the window whose bandwidth (on `basis`) reaches `target` [rad/s].
///
/// `ws` is the workspace eigenvalue range (used for [`Basis::WorkspaceEigenvalue`], where the
/// slowest rate is exactly linear in c). For [`Basis::LoopBandwidth`] the bandwidth is taken
/// to grow with c (true for the NDO's first-order channels): a geometric scan upward from the
/// lower end, then bisection to 0.1 %.
pub fn propose_c(
    b: &LoopBuilder,
    w: &GainWindow,
    ws: &NdoEigenRange,
    target: f64,
    basis: Basis,
) -> Result<Proposal, TuningError> {
    if !(target.is_finite() && target > 0.0) {
        return Err(TuningError::BadTarget(target));
    }
    if !w.stable_at_lower {
        return Err(TuningError::EmptyWindow { lower: w.lower() });
    }
    let upper = w.upper.unwrap_or(w.cap);
    let rate = |c: f64| match basis {
        Basis::LoopBandwidth => slowest_link_bandwidth(b, c),
        Basis::WorkspaceEigenvalue => c * ws.per_unit_c_min_re,
    };
    let lower = w.lower();
    let at_lower = rate(lower);
    if at_lower >= target {
        return Ok(Proposal {
            target_rad_s: target,
            basis,
            c: lower,
            achieved_rad_s: at_lower,
        });
    }
    let reachable = rate(upper);
    // (NaN, an unstable upper end, counts as not reached.)
    let reached = reachable >= target;
    if !reached {
        return Err(TuningError::TargetAboveWindow {
            target,
            upper,
            reachable,
        });
    }
    let (mut lo, mut hi) = (lower, upper);
    while hi / lo - 1.0 > 1e-3 {
        let mid = (lo * hi).sqrt();
        if rate(mid) >= target {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Ok(Proposal {
        target_rad_s: target,
        basis,
        c: hi,
        achieved_rad_s: rate(hi),
    })
}
