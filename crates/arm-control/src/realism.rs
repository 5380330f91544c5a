//! What makes the simulated plant a real arm: encoders, joint friction and the actuator
//! (`[plant.sensors]`, `[plant.friction]`, `[plant.actuator]` of the scenario). Each part is off
//! by default, and a part that is off costs nothing: [`crate::stack::Plant`] then takes exactly
//! the ideal path of the paper, bit for bit. Everything here runs in the control cycle and
//! allocates nothing.
//!
//! # Encoders ([`Encoders`])
//! The measured position of channel j (links then motors, joint side) at cycle k is
//! `y = q·round(x/q) + σ·n(seed, k, j)`: a uniform quantiser of step `q = 2π/counts` (link) or
//! `q = 2π/(counts·N)` (motor: counts are per motor revolution, N the actual gear ratio), then
//! white Gaussian noise of standard deviation σ. The noise is added after quantisation, as if
//! the interface electronics (not the code disc) were noisy; it keeps both effects separate
//! and each testable in closed form (step `q`, error variance `q²/12`, noise variance `σ²`).
//! The noise sample n(seed, k, j) is a pure function of the seed, the cycle and the channel
//! (ChaCha8 stream k, a fixed word offset per channel), so reading the sensors twice gives the
//! same value and a lockstep multi-process run reproduces the in-process one for a given seed.
//! Speeds stay exact (the driver reports them as truth).
//!
//! # Friction ([`Friction`])
//! Joint side of the gear, per channel: `τ_f(v) = b v + F_c tanh(v / v_s)`, a smooth Coulomb
//! model that RK4 integrates without chattering. It acts inside the dynamics at every RK4
//! stage state: `M q̈_L + b + h + K(q_L − q_a) = f_dis,1 − τ_fL(q̇_L)` and
//! `J q̈_a + K(q_a − q_L) = u + f_dis,2 − τ_fm(q̇_a)`. The true disturbance the plant reports
//! (run.csv's `f_*` columns, what the NDO should estimate) is therefore
//! `f_dis(t_k) − τ_f(q̇(t_k))`.
//!
//! # Actuator ([`Actuator`])
//! Between the commanded joint torque u_k and the delivered one, in this order: an optional
//! transport delay of one period (the input over [t_k, t_{k+1}) is u_{k−1}, with u_{−1} = 0),
//! a first-order lag of time constant T solved exactly over each period with the input held
//! (`u_lag(t) = u_in + (u_lag(t_k) − u_in) e^{−(t−t_k)/T}`, starting from 0 and evaluated at every
//! RK4 stage time), then saturation to ±`torque_limit_nm`. The truth does not include the
//! actuator: the estimator is given the commanded torque, as from a real driver, so the
//! difference between delivered and commanded torque shows up in the NDO's motor-side
//! estimate f̂_2.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::config::{ActuatorConfig, FrictionConfig, SensorConfig};
use arm_schema::config::expand_per_link;
use shared_types::MAX_LINKS;
use std::f64::consts::TAU;

/// Per-link values of a validated list: n values, or `off` for each link when the list is empty.
fn per_link(field: &str, v: &[f64], n: usize, off: f64) -> [f64; MAX_LINKS] {
    let mut out = [off; MAX_LINKS];
    if !v.is_empty() {
        // Scenario::validate checked the length (1 or n).
        if let Ok(e) = expand_per_link(field, v, n) {
            out[..n].copy_from_slice(&e);
        }
    }
    out
}

/// `q·round(x/q)`: the nearest multiple of the step `q` (> 0).
#[inline]
pub fn quantise(x: f64, q: f64) -> f64 {
    q * (x / q).round()
}

/// Word offset between two channels in a cycle's ChaCha stream: far more than one Gaussian
/// sample ever draws (the ziggurat rejects rarely), so channels never share random words.
const WORDS_PER_CHANNEL: u128 = 1 << 16;

/// Simulated position encoders: quantisation and seeded noise on [q_L; q_a].
#[derive(Debug, Clone)]
pub struct Encoders {
    n: usize,
    /// Quantisation step per channel [rad] (0 = exact).
    step: [f64; 2 * MAX_LINKS],
    /// Noise standard deviation per channel [rad] (0 = none).
    sigma: [f64; 2 * MAX_LINKS],
    rng: ChaCha8Rng,
    active: bool,
}

impl Encoders {
    /// Encoders of `cfg` for `n` links with the actual gear ratios `gear` (validated config).
    pub fn new(cfg: &SensorConfig, n: usize, gear: &[f64]) -> Self {
        let f = "plant.sensors";
        let link = per_link(f, &cfg.link_counts_per_rev, n, 0.0);
        let motor = per_link(f, &cfg.motor_counts_per_rev, n, 0.0);
        let link_sd = per_link(f, &cfg.link_noise_rad, n, 0.0);
        let motor_sd = per_link(f, &cfg.motor_noise_rad, n, 0.0);
        let mut step = [0.0; 2 * MAX_LINKS];
        let mut sigma = [0.0; 2 * MAX_LINKS];
        for i in 0..n {
            if link[i] > 0.0 {
                step[i] = TAU / link[i];
            }
            if motor[i] > 0.0 {
                step[n + i] = TAU / (motor[i] * gear[i]);
            }
            sigma[i] = link_sd[i];
            sigma[n + i] = motor_sd[i];
        }
        let active = step.iter().chain(&sigma).any(|&v| v > 0.0);
        Self {
            n,
            step,
            sigma,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            active,
        }
    }

    /// True when the encoders change anything (else positions are passed through exactly).
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Quantisation step of channel `ch` (links 0..n, motors n..2n), joint side [rad]; 0 = exact.
    pub fn step_size(&self, ch: usize) -> f64 {
        self.step[ch]
    }

    /// The measurement of the true positions `q` = [q_L; q_a] (2n) at cycle `k` into `out[..2n]`.
    pub fn measure(&self, k: u64, q: &[f64], out: &mut [f64; 2 * MAX_LINKS]) {
        let m = 2 * self.n;
        out[..m].copy_from_slice(&q[..m]);
        if !self.active {
            return;
        }
        let mut rng = None::<ChaCha8Rng>;
        for ch in 0..m {
            if self.step[ch] > 0.0 {
                out[ch] = quantise(out[ch], self.step[ch]);
            }
            if self.sigma[ch] > 0.0 {
                // A copy of the seeded generator, positioned by (k, channel) only.
                let r = rng.get_or_insert_with(|| {
                    let mut r = self.rng.clone();
                    r.set_stream(k);
                    r
                });
                r.set_word_pos(ch as u128 * WORDS_PER_CHANNEL);
                let z: f64 = r.sample(StandardNormal);
                out[ch] += self.sigma[ch] * z;
            }
        }
    }
}

/// Joint friction per channel (links then motors), joint side [N m].
#[derive(Debug, Clone)]
pub struct Friction {
    n: usize,
    viscous: [f64; 2 * MAX_LINKS],
    coulomb: [f64; 2 * MAX_LINKS],
    smoothing: f64,
    active: bool,
}

impl Friction {
    /// Friction of `cfg` for `n` links (validated config).
    pub fn new(cfg: &FrictionConfig, n: usize) -> Self {
        let f = "plant.friction";
        let lists = [
            per_link(f, &cfg.link_viscous_nms_rad, n, 0.0),
            per_link(f, &cfg.link_coulomb_nm, n, 0.0),
            per_link(f, &cfg.motor_viscous_nms_rad, n, 0.0),
            per_link(f, &cfg.motor_coulomb_nm, n, 0.0),
        ];
        let mut viscous = [0.0; 2 * MAX_LINKS];
        let mut coulomb = [0.0; 2 * MAX_LINKS];
        viscous[..n].copy_from_slice(&lists[0][..n]);
        coulomb[..n].copy_from_slice(&lists[1][..n]);
        viscous[n..2 * n].copy_from_slice(&lists[2][..n]);
        coulomb[n..2 * n].copy_from_slice(&lists[3][..n]);
        let active = viscous.iter().chain(&coulomb).any(|&v| v > 0.0);
        Self {
            n,
            viscous,
            coulomb,
            smoothing: cfg.coulomb_smoothing_rad_s,
            active,
        }
    }

    /// True when any channel has friction.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// τ_f(v) = b v + F_c tanh(v / v_s) of channel `ch` (links 0..n, motors n..2n) [N m].
    #[inline]
    pub fn torque(&self, ch: usize, v: f64) -> f64 {
        self.viscous[ch] * v + self.coulomb[ch] * (v / self.smoothing).tanh()
    }

    /// Subtracts τ_f at the speeds of state `x` = [q_L; q_a; q̇_L; q̇_a] from `f` (2n): the
    /// friction enters eq. (1) where f_dis does.
    #[inline]
    pub fn subtract(&self, x: &[f64], f: &mut [f64; 2 * MAX_LINKS]) {
        if !self.active {
            return;
        }
        let m = 2 * self.n;
        for ch in 0..m {
            f[ch] -= self.torque(ch, x[m + ch]);
        }
    }
}

/// Amplifier and motor between the commanded and the delivered joint torque.
#[derive(Debug, Clone)]
pub struct Actuator {
    n: usize,
    limit: [f64; MAX_LINKS],
    saturates: bool,
    lag_s: f64,
    /// e^{−dt/T}: the lag's decay over one period.
    decay: f64,
    delay: bool,
    /// Command of the last cycle (what a one-period delay delivers next).
    previous: [f64; MAX_LINKS],
    /// Input held over the current period (after the delay).
    input: [f64; MAX_LINKS],
    /// Lag output at the start of the current period.
    lagged: [f64; MAX_LINKS],
    active: bool,
}

impl Actuator {
    /// Actuator of `cfg` for `n` links at loop period `dt` [s] (validated config).
    pub fn new(cfg: &ActuatorConfig, n: usize, dt: f64) -> Self {
        let limit = per_link(
            "plant.actuator.torque_limit_nm",
            &cfg.torque_limit_nm,
            n,
            f64::INFINITY,
        );
        let saturates = !cfg.torque_limit_nm.is_empty();
        let lag_s = cfg.lag_s;
        let delay = cfg.delay_periods > 0;
        Self {
            n,
            limit,
            saturates,
            lag_s,
            decay: if lag_s > 0.0 {
                (-dt / lag_s).exp()
            } else {
                0.0
            },
            delay,
            previous: [0.0; MAX_LINKS],
            input: [0.0; MAX_LINKS],
            lagged: [0.0; MAX_LINKS],
            active: saturates || lag_s > 0.0 || delay,
        }
    }

    /// True when the delivered torque can differ from the command.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Starts a period with command `u` (n): with a delay the input becomes the last command.
    #[inline]
    pub fn command(&mut self, u: &[f64]) {
        let n = self.n;
        if self.delay {
            self.input[..n].copy_from_slice(&self.previous[..n]);
            self.previous[..n].copy_from_slice(&u[..n]);
        } else {
            self.input[..n].copy_from_slice(&u[..n]);
        }
    }

    /// Delivered torque `tau` seconds into the current period (0 ≤ tau ≤ dt) into `out[..n]`.
    #[inline]
    pub fn delivered_at(&self, tau: f64, out: &mut [f64; MAX_LINKS]) {
        let n = self.n;
        if self.lag_s > 0.0 {
            let e = (-tau / self.lag_s).exp();
            for i in 0..n {
                out[i] = self.input[i] + (self.lagged[i] - self.input[i]) * e;
            }
        } else {
            out[..n].copy_from_slice(&self.input[..n]);
        }
        if self.saturates {
            for i in 0..n {
                out[i] = out[i].clamp(-self.limit[i], self.limit[i]);
            }
        }
    }

    /// What the drive accepts of command `u` (n) into `out[..n]`: the command clamped to its
    /// peak torque. This is what a drive reports back as its torque setpoint (lag and delay
    /// are dynamics it does not report).
    #[inline]
    pub fn accepted(&self, u: &[f64], out: &mut [f64]) {
        let n = self.n;
        out[..n].copy_from_slice(&u[..n]);
        if self.saturates {
            for i in 0..n {
                out[i] = out[i].clamp(-self.limit[i], self.limit[i]);
            }
        }
    }

    /// Ends the period: the lag state moves on to t_{k+1}.
    #[inline]
    pub fn finish(&mut self) {
        if self.lag_s > 0.0 {
            for i in 0..self.n {
                self.lagged[i] = self.input[i] + (self.lagged[i] - self.input[i]) * self.decay;
            }
        }
    }
}
