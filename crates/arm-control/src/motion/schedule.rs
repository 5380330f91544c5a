//! Gains scheduled along a path: LQR and observer designs computed off the loop at points of
//! the reference (every `motion.schedule_step_s`), linearised about the reference's state and
//! feed-forward torque there (with gravity, a payload or the speed terms of a moving arm the
//! linearisation moves), and interpolated linearly in time between two points on the loop.
//! Before a path's first point the schedule holds the gains in force before it; after its
//! last, the last.

use crate::config::Scenario;
use crate::design::{gains_at, linearize, linearize_fd, Design, DesignError};
use crate::model::SmallMat;
use crate::motion::flat::{FeedForward, RefPoint};
use crate::motion::plan::Trajectory;
use shared_types::MAX_LINKS;

/// Most design points one path may have; a longer path gets them further apart.
pub const MAX_POINTS: usize = 2000;

/// One design point.
#[derive(Debug, Clone, PartialEq)]
pub struct GainPoint {
    /// Its time [s].
    pub t: f64,
    /// Which design it is: two neighbours with the same id hold the same gains, and the
    /// blend between them is exactly that design (no rounding of a blend of equals).
    pub id: u64,
    /// LQR gain, n x 4n row-major (motor-torque convention of [`Design::lqr_gain`]).
    pub k: Vec<f64>,
    /// Discrete observer matrix `[Φ | Γ_u | Γ₀ | Γ₁ | Γ_f]`, row-major.
    pub w: Vec<f64>,
    /// M(q_d) at the point: the observer's disturbance input is exact there.
    pub m_op: SmallMat,
}

/// The design points of a run, in time order.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    n: usize,
    /// Columns of every point's `w`.
    pub cols: usize,
    /// Γ_f columns (0 or 2n).
    pub f_cols: usize,
    points: Vec<GainPoint>,
}

/// Which points the gains at an instant come from: `(1 − alpha)` of point `i` plus `alpha`
/// of point `i + 1` (alpha = 0 where there is no next point).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Blend {
    /// The earlier point.
    pub i: usize,
    /// Weight of the next point, in [0, 1).
    pub alpha: f64,
}

impl Schedule {
    /// The set point's design alone: fixed gains.
    pub fn fixed(d: &Design) -> Self {
        let n = d.n;
        let ns = 4 * n;
        let mut k = vec![0.0; n * ns];
        for r in 0..n {
            for c in 0..ns {
                k[r * ns + c] = d.lqr_gain[(r, c)];
            }
        }
        let mut m_op = [[0.0; MAX_LINKS]; MAX_LINKS];
        d.model.mass_matrix(&d.x_op[..n], &mut m_op);
        Self {
            n,
            cols: d.observer.cols,
            f_cols: d.observer.f_cols,
            points: vec![GainPoint {
                t: 0.0,
                id: 0,
                k,
                w: d.observer.w.clone(),
                m_op,
            }],
        }
    }

    /// The points.
    pub fn points(&self) -> &[GainPoint] {
        &self.points
    }

    /// Designs along `traj` from `t0` to `t1`, about `step` apart (at most [`MAX_POINTS`]).
    pub fn along(
        s: &Scenario,
        ff: &FeedForward,
        traj: &Trajectory,
        (t0, t1): (f64, f64),
        step: f64,
    ) -> Result<Vec<GainPoint>, DesignError> {
        let span = (t1 - t0).max(0.0);
        let count = ((span / step).ceil() as usize).clamp(1, MAX_POINTS - 1);
        let model = ff.model();
        let n = model.n();
        let mut r = RefPoint::default();
        let mut out = Vec::with_capacity(count + 1);
        for p in 0..=count {
            let t = t0 + span * p as f64 / count as f64;
            ff.at(t, |t, o| traj.eval(t, o), &mut r);
            let still = r.q[..n].iter().all(|q| q[1..].iter().all(|&d| d == 0.0));
            // At rest the analytic linearisation about the equilibrium (what the set point's
            // design uses); moving, the Jacobians of the full model at the reference.
            let (a, b) = if still {
                linearize(model, &r.x)
            } else {
                linearize_fd(model, &r.x[..4 * n], &r.u[..n], 1e-6)
            };
            let g = gains_at(s, model, &r.x, &a, &b)?;
            let ns = 4 * n;
            let mut k = vec![0.0; n * ns];
            for row in 0..n {
                for c in 0..ns {
                    k[row * ns + c] = g.K[(row, c)];
                }
            }
            let mut m_op = [[0.0; MAX_LINKS]; MAX_LINKS];
            let q: Vec<f64> = (0..n).map(|j| r.q[j][0]).collect();
            model.mass_matrix(&q, &mut m_op);
            out.push(GainPoint {
                t,
                id: 0,
                k,
                w: g.observer.w,
                m_op,
            });
        }
        Ok(out)
    }

    /// This schedule before `t`, then `points` (from `t` on, numbered anew). The gains in
    /// force at `t` are held until then: a copy of them is the point just before the new
    /// ones, so the old schedule is not blended into the new path's first design.
    pub fn spliced(&self, t: f64, points: Vec<GainPoint>) -> Self {
        let held = self.held_at(t);
        let keep = self.points.partition_point(|p| p.t < t).max(1);
        let mut out = self.clone();
        out.points.truncate(keep);
        if out.points.last().is_some_and(|p| p.t < t) {
            out.points.push(held);
        }
        let first = out.points.iter().map(|p| p.id).max().unwrap_or(0) + 1;
        for (id, mut p) in (first..).zip(points) {
            p.id = id;
            out.points.push(p);
        }
        out
    }

    /// The gains in force at `t` as a point at `t`: a point itself (same id), or a blend of
    /// two (a new id).
    fn held_at(&self, t: f64) -> GainPoint {
        self.held_of(self.blend(t), t)
    }

    /// The gains of the blend `b` of this schedule's points, alone, as a point at `t`: what a
    /// motion stopped there holds (an abort), before the next goal is spliced in.
    pub fn held(&self, t: f64, b: Blend) -> Self {
        Self {
            n: self.n,
            cols: self.cols,
            f_cols: self.f_cols,
            points: vec![self.held_of(b, t)],
        }
    }

    /// The gains of blend `b` as a point at `t`.
    fn held_of(&self, b: Blend, t: f64) -> GainPoint {
        let p = &self.points[b.i];
        if b.alpha == 0.0 {
            return GainPoint { t, ..p.clone() };
        }
        let q = &self.points[b.i + 1];
        let mix = |a: &[f64], c: &[f64]| -> Vec<f64> {
            a.iter()
                .zip(c)
                .map(|(x, y)| (1.0 - b.alpha) * x + b.alpha * y)
                .collect()
        };
        let mut m_op = p.m_op;
        for (r, row) in m_op.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = (1.0 - b.alpha) * p.m_op[r][c] + b.alpha * q.m_op[r][c];
            }
        }
        GainPoint {
            t,
            id: self.points.iter().map(|p| p.id).max().unwrap_or(0) + 1,
            k: mix(&p.k, &q.k),
            w: mix(&p.w, &q.w),
            m_op,
        }
    }

    /// The blend at time `t`. Allocates nothing.
    #[inline]
    pub fn blend(&self, t: f64) -> Blend {
        let i = self.points.partition_point(|p| p.t <= t).saturating_sub(1);
        match self.points.get(i + 1) {
            Some(next) if t > self.points[i].t && next.id != self.points[i].id => Blend {
                i,
                alpha: ((t - self.points[i].t) / (next.t - self.points[i].t)).min(1.0),
            },
            _ => Blend { i, alpha: 0.0 },
        }
    }

    /// Point `i`.
    #[inline]
    pub fn point(&self, i: usize) -> &GainPoint {
        &self.points[i]
    }

    /// Number of links.
    pub fn n(&self) -> usize {
        self.n
    }
}
