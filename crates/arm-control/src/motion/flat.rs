//! Flatness-based feed-forward of the nominal model: from the link reference q_d (and its
//! derivatives) the whole state reference x_d = [q_d; θ_d; q̇_d; θ̇_d] and the torque u_d that
//! makes the nominal Spong model follow it exactly (the link angles are a flat output).
//!
//! With the link-side torque τ(t) = M(q_d) q̈_d + b(q_d, q̇_d) + h(q_d):
//! θ_d = q_d + K⁻¹ τ, θ̇_d = q̇_d + K⁻¹ τ̇, θ̈_d = q̈_d + K⁻¹ τ̈, u_d = J θ̈_d + τ.
//! τ̇ and τ̈ are taken by central differences of τ along the reference ([`FD_STEP_S`] apart):
//! the model's M, b and h are plain f64 functions, and differentiating them by hand for n
//! links is what the differences replace; the reference is an exact polynomial, so their
//! error is the stencil's alone (tested against the closed form of a pendulum).
//!
//! With the feed-forward off the reference is quasi-static: θ_d = q_d + K⁻¹ h(q_d),
//! θ̇_d = q̇_d, u_d = h(q_d), what a regulator to a moving set point would use.

use crate::model::{ArmModel, SmallMat};
use crate::motion::segment::{JointState, DERIVS};
use crate::MAX_STATES;
use shared_types::MAX_LINKS;

/// Step of the central differences of τ [s].
pub const FD_STEP_S: f64 = 1e-4;

/// The reference at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefPoint {
    /// Time [s].
    pub t: f64,
    /// Link reference per joint `[q, q̇, q̈, q⃛, q⁗]`.
    pub q: [JointState; MAX_LINKS],
    /// State reference x_d (4n) in the order of eq. (41).
    pub x: [f64; MAX_STATES],
    /// Torque reference u_d (n) [N m], joint side.
    pub u: [f64; MAX_LINKS],
}

impl Default for RefPoint {
    fn default() -> Self {
        Self {
            t: 0.0,
            q: [[0.0; DERIVS]; MAX_LINKS],
            x: [0.0; MAX_STATES],
            u: [0.0; MAX_LINKS],
        }
    }
}

/// Feed-forward of one nominal model. `at` allocates nothing.
#[derive(Debug, Clone)]
pub struct FeedForward {
    model: ArmModel,
    /// Flatness feed-forward on; off: quasi-static (see the module docs).
    pub on: bool,
}

impl FeedForward {
    /// Feed-forward of `model`, on or off.
    pub fn new(model: ArmModel, on: bool) -> Self {
        Self { model, on }
    }

    /// The model.
    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// τ = M(q) q̈ + b(q, q̇) + h(q) of the joints' states `s` into `out[..n]`.
    pub fn link_torque(&self, s: &[JointState], out: &mut [f64; MAX_LINKS]) {
        let n = self.model.n();
        let mut q = [0.0; MAX_LINKS];
        let mut dq = [0.0; MAX_LINKS];
        for j in 0..n {
            q[j] = s[j][0];
            dq[j] = s[j][1];
        }
        let mut m: SmallMat = [[0.0; MAX_LINKS]; MAX_LINKS];
        let mut b = [0.0; MAX_LINKS];
        let mut h = [0.0; MAX_LINKS];
        self.model
            .dynamics(&q[..n], &dq[..n], &mut m, &mut b, &mut h);
        for i in 0..n {
            let mq: f64 = (0..n).map(|c| m[i][c] * s[c][2]).sum();
            out[i] = mq + b[i] + h[i];
        }
    }

    /// The reference at time `t` of the link trajectory `eval` (which writes the joints'
    /// states at a time) into `out`.
    pub fn at(&self, t: f64, eval: impl Fn(f64, &mut [JointState]), out: &mut RefPoint) {
        let n = self.model.n();
        out.t = t;
        eval(t, &mut out.q[..n]);
        let k = self.model.stiffness();
        let j = self.model.motor_inertia();
        if !self.on {
            let mut q = [0.0; MAX_LINKS];
            for i in 0..n {
                q[i] = out.q[i][0];
            }
            let mut h = [0.0; MAX_LINKS];
            self.model.gravity(&q[..n], &mut h);
            for i in 0..n {
                out.x[i] = q[i];
                out.x[n + i] = q[i] + h[i] / k[i];
                out.x[2 * n + i] = out.q[i][1];
                out.x[3 * n + i] = out.q[i][1];
                out.u[i] = h[i];
            }
            return;
        }
        let mut side = [[0.0; DERIVS]; MAX_LINKS];
        let (mut tm, mut t0, mut tp) = ([0.0; MAX_LINKS], [0.0; MAX_LINKS], [0.0; MAX_LINKS]);
        self.link_torque(&out.q[..n], &mut t0);
        eval(t - FD_STEP_S, &mut side[..n]);
        self.link_torque(&side[..n], &mut tm);
        eval(t + FD_STEP_S, &mut side[..n]);
        self.link_torque(&side[..n], &mut tp);
        let e = FD_STEP_S;
        for i in 0..n {
            let dtau = (tp[i] - tm[i]) / (2.0 * e);
            let ddtau = (tp[i] - 2.0 * t0[i] + tm[i]) / (e * e);
            let q = &out.q[i];
            out.x[i] = q[0];
            out.x[n + i] = q[0] + t0[i] / k[i];
            out.x[2 * n + i] = q[1];
            out.x[3 * n + i] = q[1] + dtau / k[i];
            out.u[i] = j[i] * (q[2] + ddtau / k[i]) + t0[i];
        }
    }

    /// The reference of a joint state held still at `q` (n): the static equilibrium, exactly
    /// [`ArmModel::equilibrium`].
    pub fn hold(&self, q: &[f64], out: &mut RefPoint) {
        let n = self.model.n();
        for i in 0..n {
            out.q[i] = [q[i], 0.0, 0.0, 0.0, 0.0];
        }
        self.model.equilibrium(q, &mut out.x, &mut out.u);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ArmParams;

    /// One link with gravity: M = I + m l_c² ... as the model builds it; τ = M q̈ + g G cos q.
    fn pendulum() -> ArmModel {
        ArmModel::new(&ArmParams {
            n_links: 1,
            link_mass_kg: vec![2.0],
            link_length_m: vec![1.0],
            link_com_m: vec![0.5],
            link_inertia_kgm2: vec![0.2],
            payload_mass_kg: 0.0,
            gravity_m_s2: 9.81,
            joint_stiffness_nm_rad: vec![800.0],
            motor_inertia_kgm2: vec![0.05],
            gear_ratio: vec![4.0],
        })
    }

    #[test]
    fn the_feed_forward_is_the_closed_form_of_a_flexible_pendulum() {
        let model = pendulum();
        let ff = FeedForward::new(model.clone(), true);
        // q(t) = a sin(w t): every derivative in closed form.
        let (a, w) = (0.7, 3.0);
        let q = move |t: f64, out: &mut [JointState]| {
            let (s, c) = (w * t).sin_cos();
            out[0] = [
                a * s,
                a * w * c,
                -a * w * w * s,
                -a * w.powi(3) * c,
                a * w.powi(4) * s,
            ];
        };
        // The model's constants: M = m_11 (constant for one link), G from gravity at 0.
        let mut m = [[0.0; MAX_LINKS]; MAX_LINKS];
        model.mass_matrix(&[0.0], &mut m);
        let inertia = m[0][0];
        let mut h = [0.0; MAX_LINKS];
        model.gravity(&[0.0], &mut h);
        let g = h[0];
        let (k, j) = (model.stiffness()[0], model.motor_inertia()[0]);
        let mut r = RefPoint::default();
        for t in [0.0, 0.3, 1.1, 2.5] {
            ff.at(t, q, &mut r);
            let mut s = [[0.0; DERIVS]];
            q(t, &mut s);
            let [q0, q1, q2, q3, q4] = s[0];
            let tau = inertia * q2 + g * q0.cos();
            let dtau = inertia * q3 - g * q0.sin() * q1;
            let ddtau = inertia * q4 - g * (q0.cos() * q1 * q1 + q0.sin() * q2);
            let want_x = [q0, q0 + tau / k, q1, q1 + dtau / k];
            let want_u = j * (q2 + ddtau / k) + tau;
            for i in 0..4 {
                assert!(
                    (r.x[i] - want_x[i]).abs() < 1e-9,
                    "x[{i}] at {t}: {} vs {}",
                    r.x[i],
                    want_x[i]
                );
            }
            assert!(
                (r.u[0] - want_u).abs() < 1e-6 * (1.0 + want_u.abs()),
                "u at {t}: {} vs {want_u}",
                r.u[0]
            );
        }
    }

    #[test]
    fn holding_still_is_the_static_equilibrium_bit_for_bit() {
        let model = pendulum();
        let ff = FeedForward::new(model.clone(), true);
        let mut x0 = [0.0; MAX_STATES];
        let mut u0 = [0.0; MAX_LINKS];
        model.equilibrium(&[0.4], &mut x0, &mut u0);
        let mut r = RefPoint::default();
        ff.at(2.0, |_, o| o[0] = [0.4, 0.0, 0.0, 0.0, 0.0], &mut r);
        assert_eq!(&r.x[..4], &x0[..4]);
        assert_eq!(r.u[0], u0[0]);
        let mut h = RefPoint::default();
        ff.hold(&[0.4], &mut h);
        assert_eq!((h.x, h.u), (r.x, r.u));
    }
}
