//! The three run-time tasks of the stack, free of IPC: [`Plant`] (the simulated actual arm),
//! [`Estimator`] (state observer + NDO) and [`Controller`] (LQR + NDO compensation).
//!
//! The in-process simulator and the three service processes call exactly these `step`s in the
//! same order with the same numbers, which is what makes a lockstep multi-process run
//! byte-identical to the in-process one. No `step` allocates or returns an error: bad data is
//! held and flagged.

use crate::config::Scenario;
use crate::design::Design;
use crate::disturbance::Profile;
use crate::model::{ArmModel, Rk4};
use crate::motion::{Monitor, RefNow, Tracking};
use crate::ndo::Ndo;
use crate::observer::StateObserver;
use crate::realism::{Actuator, Encoders, Friction};
use crate::MAX_STATES;
use shared_types::MAX_LINKS;
use std::sync::Arc;

/// Simulated actual arm: RK4 substeps per period, torque held, disturbances applied, and the
/// configured encoders, friction and actuator of [`crate::realism`] (each skipped when off).
#[derive(Debug, Clone)]
pub struct Plant {
    model: ArmModel,
    profile: Profile,
    rk4: Rk4,
    dt: f64,
    x: [f64; MAX_STATES],
    k: u64,
    encoders: Encoders,
    friction: Friction,
    actuator: Actuator,
}

impl Plant {
    /// The scenario's actual arm at x(0).
    pub fn new(s: &Scenario) -> Self {
        let n = s.n();
        let mut x = [0.0; MAX_STATES];
        x[..4 * n].copy_from_slice(&s.x0);
        let arm = s.actual_arm();
        let p = &s.plant;
        Self {
            model: ArmModel::new(&arm),
            profile: s.profile(),
            rk4: Rk4::new(n, s.dt(), s.timing.rk4_substeps),
            dt: s.dt(),
            x,
            k: 0,
            encoders: Encoders::new(&p.sensors, n, &arm.gear_ratio),
            friction: Friction::new(&p.friction, n),
            actuator: Actuator::new(&p.actuator, n, s.dt()),
        }
    }

    /// Number of links.
    pub fn n(&self) -> usize {
        self.model.n()
    }

    /// Cycle index k of the current state.
    pub fn cycle(&self) -> u64 {
        self.k
    }

    /// Time t_k = k dt [s] of the current state.
    pub fn time(&self) -> f64 {
        self.k as f64 * self.dt
    }

    /// True state x(t_k) (4n entries used).
    pub fn state(&self) -> &[f64; MAX_STATES] {
        &self.x
    }

    /// What the encoders report at t_k: [q_L; q_a] (2n) into `out`, quantised and noisy as
    /// configured (the exact positions when `[plant.sensors]` is off). Reading twice in one
    /// cycle gives the same values.
    pub fn measure(&self, out: &mut [f64; 2 * MAX_LINKS]) {
        self.encoders.measure(self.k, &self.x[..2 * self.n()], out);
    }

    /// The torque the actuator accepts of command `u` (n) into `out[..n]`: clamped to its
    /// peak torque, as a drive reports it. The estimator is given this, not the command, so
    /// that saturation does not wind the NDO up.
    pub fn accepted_torque(&self, u: &[f64], out: &mut [f64]) {
        self.actuator.accepted(u, out);
    }

    /// The plant's encoders.
    pub fn encoders(&self) -> &Encoders {
        &self.encoders
    }

    /// The plant's joint friction.
    pub fn friction(&self) -> &Friction {
        &self.friction
    }

    /// True disturbance at t_k into `out[..2n]`: the applied f_dis(t_k) minus the joint friction
    /// τ_f(q̇(t_k)), i.e. everything the nominal model leaves out but the actuator.
    pub fn disturbance(&self, out: &mut [f64; 2 * MAX_LINKS]) {
        self.profile.eval_into(self.time(), out);
        self.friction.subtract(&self.x, out);
    }

    /// Integrates over [t_k, t_{k+1}) with the command `u` (n, joint side); the actuator
    /// delivers it (delayed, lagged, saturated as configured) and friction acts at every stage.
    pub fn step(&mut self, u: &[f64]) {
        let t = self.time();
        let profile = &self.profile;
        if self.friction.is_active() || self.actuator.is_active() {
            self.actuator.command(u);
            let (friction, actuator) = (&self.friction, &self.actuator);
            self.rk4
                .step_with(&self.model, &mut self.x, t, |ts, xs, ua, f| {
                    profile.eval_into(ts, f);
                    friction.subtract(xs, f);
                    actuator.delivered_at(ts - t, ua);
                });
            self.actuator.finish();
        } else {
            // The paper's ideal plant, untouched.
            self.rk4.step(&self.model, &mut self.x, t, u, |ts, f| {
                profile.eval_into(ts, f)
            });
        }
        self.k += 1;
    }
}

/// Output of one estimator cycle.
#[derive(Debug, Clone, Copy)]
pub struct Estimate {
    /// x̃ of eq. (50): measured positions [q_L; q_a] then estimated speeds [q̇_L; q̇_a] (4n).
    pub x_tilde: [f64; MAX_STATES],
    /// Full observer state x̂ (4n).
    pub x_hat: [f64; MAX_STATES],
    /// NDO estimate [f̂_1; f̂_2] (2n) [N m].
    pub f_hat: [f64; 2 * MAX_LINKS],
    /// True when the input held NaN/inf and the last good values were used instead.
    pub invalid_input: bool,
}

/// State observer + NDO on measured positions and the torque actually applied.
#[derive(Debug, Clone)]
pub struct Estimator {
    n: usize,
    observer: StateObserver,
    ndo: Ndo,
    started: bool,
    last: Estimate,
    y_good: [f64; 2 * MAX_LINKS],
    u_good: [f64; MAX_LINKS],
    /// Nominal model and M(q_op): the observer's disturbance input at the measured posture.
    model: ArmModel,
    m_op: crate::model::SmallMat,
    /// Scratch for M(q) at the measured posture (kept, not cleared per cycle).
    m_scratch: crate::model::SmallMat,
    /// Whether the observer takes f̂ (`observer.use_disturbance_estimate`).
    feeds_f_hat: bool,
    /// The reference it estimates about, with its gains along the path (motion).
    tracking: Option<Arc<Tracking>>,
    /// The reference of the current cycle, and the torque reference of the last one.
    now: RefNow,
    u_ref_prev: [f64; MAX_LINKS],
    /// The path-tolerance watch.
    monitor: Monitor,
    /// Number of cycles whose input was replaced by the last good one.
    pub invalid_inputs: u64,
}

impl Estimator {
    /// Estimator for a design, starting from the scenario's x̂(0).
    pub fn new(d: &Design, s: &Scenario) -> Self {
        Self {
            n: d.n,
            observer: StateObserver::new(d, &s.x_hat0),
            ndo: Ndo::new(d.model.clone(), d.ndo_c, d.dt),
            started: false,
            last: Estimate {
                x_tilde: [0.0; MAX_STATES],
                x_hat: [0.0; MAX_STATES],
                f_hat: [0.0; 2 * MAX_LINKS],
                invalid_input: false,
            },
            y_good: [0.0; 2 * MAX_LINKS],
            u_good: [0.0; MAX_LINKS],
            model: d.model.clone(),
            m_op: {
                let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
                d.model.mass_matrix(&d.x_op[..d.n], &mut m);
                m
            },
            m_scratch: [[0.0; MAX_LINKS]; MAX_LINKS],
            feeds_f_hat: d.observer.f_cols > 0,
            tracking: None,
            now: RefNow::default(),
            u_ref_prev: d.u_op,
            monitor: Monitor::default(),
            invalid_inputs: 0,
        }
    }

    /// This estimator observing about the reference of `t` (see [`Self::step_at`]).
    pub fn with_tracking(mut self, t: Arc<Tracking>) -> Self {
        self.tracking = Some(t);
        self
    }

    /// The reference of the last cycle stepped with [`Self::step_at`].
    pub fn reference(&self) -> &RefNow {
        &self.now
    }

    /// The goals' watch: the abort, the last cycle's goal events.
    pub fn monitor(&self) -> &Monitor {
        &self.monitor
    }

    /// The motion it observes about.
    pub fn tracking(&self) -> Option<&Arc<Tracking>> {
        self.tracking.as_ref()
    }

    /// Swaps in the motion `t` at a cycle boundary (a live goal took effect); `t` gets the
    /// old one back, to be dropped off the loop. `resume`: the goal was planned from the
    /// abort's hold, so the motion runs again. The reference is continuous across the swap
    /// (the new motion continues the old at its start), so the observer keeps its
    /// coordinates. Allocates nothing.
    pub fn swap_tracking(&mut self, t: &mut Option<Arc<Tracking>>, resume: bool) {
        std::mem::swap(&mut self.tracking, t);
        if resume {
            self.monitor.resume();
        }
    }

    /// The observer's model is linear about q_op, where a link torque f accelerates the links by
    /// M(q_op)⁻¹ f; the arm at the measured posture q is accelerated by M(q)⁻¹ f. So f̂_1 enters
    /// as the equivalent torque M(q_op) M(q)⁻¹ f̂_1, which makes E f̂ exact at every posture.
    /// Without it the loop with the f̂-fed observer loses stability far from q_op (at the
    /// paper's x(0) already for c ≈ 90, against c ≈ 320 at q_op; see `tuning`).
    fn at_op_point(&mut self, f: &mut [f64; 2 * MAX_LINKS]) {
        let m_op = self.m_op;
        self.at_point(&m_op, f);
    }

    /// [`Self::at_op_point`] for a design point whose M is `m_op`.
    fn at_point(&mut self, m_op: &crate::model::SmallMat, f: &mut [f64; 2 * MAX_LINKS]) {
        let n = self.n;
        let m = &mut self.m_scratch;
        self.model.mass_matrix(&self.y_good[..n], m);
        let mut z = [0.0; MAX_LINKS];
        z[..n].copy_from_slice(&f[..n]);
        crate::model::cholesky_solve(n, m, &mut z);
        for i in 0..n {
            f[i] = (0..n).map(|c| m_op[i][c] * z[c]).sum();
        }
    }

    /// Takes over `old`'s state when a live change swaps this estimator (a new design) in:
    /// the observer's x̂, the NDO's f̂, the last good input and the counts carry on, so
    /// nothing jumps at the switch. Allocates nothing.
    pub fn take_state_from(&mut self, old: &Estimator) {
        let n = self.n;
        self.observer.take_state_from(&old.observer);
        self.ndo
            .take_state_from(&old.ndo, &old.last.x_tilde[2 * n..4 * n]);
        self.started = old.started;
        self.last = old.last;
        self.y_good = old.y_good;
        self.u_good = old.u_good;
        self.invalid_inputs = old.invalid_inputs;
        self.tracking = old.tracking.clone();
        self.now = old.now;
        self.u_ref_prev = old.u_ref_prev;
        self.monitor = old.monitor;
    }

    /// Cycle `k` (the driver's tick): [`Self::step`] about the reference of that cycle when
    /// tracking, else `step` itself.
    pub fn step_at(&mut self, k: u64, y: &[f64], u_prev: &[f64]) -> &Estimate {
        let Some(tr) = self.tracking.clone() else {
            return self.step(y, u_prev);
        };
        if !self.take_input(y, u_prev) {
            // Not watched: the last cycle's goal events are not this one's.
            self.monitor.clear_events();
            return &self.last;
        }
        let n = self.n;
        let before = self.now.r.x;
        if tr.at_measured(k, &self.y_good[..n], &mut self.monitor, &mut self.now) && self.started {
            // Aborted this cycle: the deviations move to the hold's coordinates.
            self.observer.rebase(&before, &self.now.r.x);
            self.u_ref_prev = self.now.r.u;
        }
        let (x_ref, blend) = (self.now.r.x, self.now.blend);
        if self.started {
            let sched = tr.schedule();
            let (p0, p1) = (
                sched.point(blend.i),
                sched.point((blend.i + 1).min(sched.points().len() - 1)),
            );
            let (mut f0, mut f1) = (self.last.f_hat, self.last.f_hat);
            if self.feeds_f_hat {
                self.at_point(&p0.m_op, &mut f0);
                if blend.alpha > 0.0 {
                    self.at_point(&p1.m_op, &mut f1);
                }
            }
            self.observer.step_about(
                &self.y_good[..2 * n],
                &self.u_good[..n],
                [&f0, &f1],
                (&x_ref, &self.u_ref_prev),
                [&p0.w, &p1.w],
                blend.alpha,
            );
        } else {
            self.observer.start_about(&self.y_good[..2 * n], &x_ref);
        }
        self.u_ref_prev = self.now.r.u;
        self.started = true;
        let e = &mut self.last;
        self.observer.estimate_about(&x_ref, &mut e.x_hat);
        self.finish_step();
        &self.last
    }

    /// Takes a cycle's input if it is finite (else counts and flags it): whether it did.
    fn take_input(&mut self, y: &[f64], u_prev: &[f64]) -> bool {
        let n = self.n;
        let bad = y[..2 * n]
            .iter()
            .chain(&u_prev[..n])
            .any(|v| !v.is_finite());
        if bad {
            // Degrade, don't propagate: keep the last estimate, count, flag.
            self.invalid_inputs += 1;
            self.last.invalid_input = true;
            return false;
        }
        self.y_good[..2 * n].copy_from_slice(&y[..2 * n]);
        self.u_good[..n].copy_from_slice(&u_prev[..n]);
        true
    }

    /// x̃ from the measurement and x̂'s speeds, then the NDO.
    fn finish_step(&mut self) {
        let n = self.n;
        let e = &mut self.last;
        e.x_tilde[..2 * n].copy_from_slice(&self.y_good[..2 * n]);
        let (pos, vel) = e.x_tilde.split_at_mut(2 * n);
        vel[..2 * n].copy_from_slice(&e.x_hat[2 * n..4 * n]);
        self.ndo
            .step(pos, &vel[..2 * n], &self.u_good[..n], &mut e.f_hat);
        e.invalid_input = false;
    }

    /// One cycle with measurement `y` = [q_L; q_a] (2n) at t_k and the torque `u_prev` (n)
    /// applied over [t_{k−1}, t_k). The first call initialises (x̂ = x̂(0), f̂ = 0).
    pub fn step(&mut self, y: &[f64], u_prev: &[f64]) -> &Estimate {
        let n = self.n;
        if !self.take_input(y, u_prev) {
            return &self.last;
        }
        if self.started {
            // f̂_{k−1}: the estimate of the last good cycle.
            let mut f_in = self.last.f_hat;
            if self.feeds_f_hat {
                self.at_op_point(&mut f_in);
            }
            self.observer
                .step(&self.y_good[..2 * n], &self.u_good[..n], &f_in);
        } else {
            self.observer.start(&self.y_good[..2 * n]);
        }
        self.started = true;
        let e = &mut self.last;
        self.observer.estimate(&mut e.x_hat);
        self.finish_step();
        &self.last
    }
}

/// Output of one controller cycle.
#[derive(Debug, Clone, Copy)]
pub struct Command {
    /// Torque to apply, u of eq. (1)/(19) [N m] (n).
    pub u: [f64; MAX_LINKS],
    /// LQR part u_c [N m] (n).
    pub u_c: [f64; MAX_LINKS],
    /// True when the estimate held NaN/inf and the last good command was repeated.
    pub invalid_input: bool,
}

/// LQR state feedback on x̃ plus NDO compensation u = u_c − f̂_1 − f̂_2 (eq. 19).
#[derive(Debug, Clone)]
pub struct Controller {
    n: usize,
    k: Vec<f64>,
    gear: [f64; MAX_LINKS],
    x_op: [f64; MAX_STATES],
    u_op: [f64; MAX_LINKS],
    /// Whether the NDO estimate is subtracted (eq. 19).
    pub compensation: bool,
    last: Command,
    /// The reference it tracks, with its gains along the path (motion).
    tracking: Option<Arc<Tracking>>,
    now: RefNow,
    /// The path-tolerance watch (the estimator's twin: same angles, same decision).
    monitor: Monitor,
    /// Number of cycles whose estimate was not finite.
    pub invalid_inputs: u64,
}

impl Controller {
    /// Controller for a design, compensation on or off.
    pub fn new(d: &Design, compensation: bool) -> Self {
        let n = d.n;
        let ns = 4 * n;
        let mut k = vec![0.0; n * ns];
        for r in 0..n {
            for c in 0..ns {
                k[r * ns + c] = d.lqr_gain[(r, c)];
            }
        }
        let mut gear = [0.0; MAX_LINKS];
        gear[..n].copy_from_slice(d.model.gear_ratio());
        Self {
            n,
            k,
            gear,
            x_op: d.x_op,
            u_op: d.u_op,
            compensation,
            last: Command {
                u: [0.0; MAX_LINKS],
                u_c: [0.0; MAX_LINKS],
                invalid_input: false,
            },
            tracking: None,
            now: RefNow::default(),
            monitor: Monitor::default(),
            invalid_inputs: 0,
        }
    }

    /// The motion's abort, if its path tolerance was exceeded.
    pub fn monitor(&self) -> &Monitor {
        &self.monitor
    }

    /// This controller tracking the reference of `t` (see [`Self::step_at`]).
    pub fn with_tracking(mut self, t: Arc<Tracking>) -> Self {
        self.tracking = Some(t);
        self
    }

    /// The reference of the last cycle stepped with [`Self::step_at`] (the hold at the set
    /// point without motion).
    pub fn reference(&self) -> &RefNow {
        &self.now
    }

    /// Whether it tracks a reference.
    pub fn is_tracking(&self) -> bool {
        self.tracking.is_some()
    }

    /// The motion it tracks.
    pub fn tracking(&self) -> Option<&Arc<Tracking>> {
        self.tracking.as_ref()
    }

    /// [`Estimator::swap_tracking`]'s twin.
    pub fn swap_tracking(&mut self, t: &mut Option<Arc<Tracking>>, resume: bool) {
        std::mem::swap(&mut self.tracking, t);
        if resume {
            self.monitor.resume();
        }
    }

    /// Cycle `k` (the driver's tick) on x̃ (4n) and f̂ (2n): when tracking,
    /// `u = u_d + N (−K(t) (x̃ − x_d))` with the reference and gains of cycle k, minus f̂ as in
    /// eq. (19); else [`Self::step`].
    #[inline]
    pub fn step_at(&mut self, k: u64, x_tilde: &[f64], f_hat: &[f64]) -> &Command {
        let Some(tr) = self.tracking.clone() else {
            return self.step(x_tilde, f_hat);
        };
        let n = self.n;
        let ns = 4 * n;
        if self.refuses(x_tilde, f_hat) {
            self.monitor.clear_events();
            return &self.last;
        }
        tr.at_measured(k, &x_tilde[..n], &mut self.monitor, &mut self.now);
        let sched = tr.schedule();
        let b = self.now.blend;
        let (k0, k1) = (
            &sched.point(b.i).k,
            &sched.point((b.i + 1).min(sched.points().len() - 1)).k,
        );
        let mut e = [0.0; MAX_STATES];
        for i in 0..ns {
            e[i] = x_tilde[i] - self.now.r.x[i];
        }
        let c = &mut self.last;
        for r in 0..n {
            let dot = |k: &[f64]| -> f64 {
                let row = &k[r * ns..(r + 1) * ns];
                let mut tau = 0.0;
                for (a, b) in row.iter().zip(&e[..ns]) {
                    tau -= a * b;
                }
                tau
            };
            let tau = if b.alpha == 0.0 {
                dot(k0)
            } else {
                (1.0 - b.alpha) * dot(k0) + b.alpha * dot(k1)
            };
            c.u_c[r] = self.now.r.u[r] + self.gear[r] * tau;
            c.u[r] = if self.compensation {
                c.u_c[r] - f_hat[r] - f_hat[n + r]
            } else {
                c.u_c[r]
            };
        }
        c.invalid_input = false;
        &self.last
    }

    /// Takes over `old`'s last command and counts when a live change swaps this controller (a
    /// new gain, operating point or compensation setting) in. Allocates nothing.
    pub fn take_state_from(&mut self, old: &Controller) {
        self.last = old.last;
        self.invalid_inputs = old.invalid_inputs;
        self.tracking = old.tracking.clone();
        self.now = old.now;
        self.monitor = old.monitor;
    }

    /// Whether x̃ (4n) or f̂ (2n) holds a non-finite value: then counted and flagged, and
    /// the last command stands.
    #[inline]
    fn refuses(&mut self, x_tilde: &[f64], f_hat: &[f64]) -> bool {
        let n = self.n;
        let bad = x_tilde[..4 * n]
            .iter()
            .chain(&f_hat[..2 * n])
            .any(|v| !v.is_finite());
        if bad {
            self.invalid_inputs += 1;
            self.last.invalid_input = true;
        }
        bad
    }

    /// One cycle on x̃ (4n) and f̂ (2n).
    #[inline]
    pub fn step(&mut self, x_tilde: &[f64], f_hat: &[f64]) -> &Command {
        let n = self.n;
        let ns = 4 * n;
        if self.refuses(x_tilde, f_hat) {
            return &self.last;
        }
        let mut e = [0.0; MAX_STATES];
        for i in 0..ns {
            e[i] = x_tilde[i] - self.x_op[i];
        }
        let c = &mut self.last;
        for r in 0..n {
            let row = &self.k[r * ns..(r + 1) * ns];
            let mut tau = 0.0;
            for (a, b) in row.iter().zip(&e[..ns]) {
                tau -= a * b;
            }
            c.u_c[r] = self.u_op[r] + self.gear[r] * tau;
            c.u[r] = if self.compensation {
                c.u_c[r] - f_hat[r] - f_hat[n + r]
            } else {
                c.u_c[r]
            };
        }
        c.invalid_input = false;
        &self.last
    }
}

impl Estimator {
    /// Times the NDO's state went non-finite and was reset to f̂ = 0 ([`Ndo::resets`]).
    pub fn ndo_resets(&self) -> u64 {
        self.ndo.resets()
    }
}
