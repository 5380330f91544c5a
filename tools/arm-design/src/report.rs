//! The design report of one scenario and one gain: computed by [`analyse`], written as
//! `design.json` (serde) and printed by [`render`].

use std::fmt::Write as _;

use arm_control::config::Scenario;
use arm_control::design::{Design, DesignError};
use arm_control::tuning::{
    frequency_grid, gain_window, loop_response, measurement_variance, ndo_error_eigenvalues, poles,
    propose_c, standalone_response, Basis, FrequencyResponse, GainWindow, LoopBuilder,
    NdoEigenRange, NoiseRow, Poles, Postures, Proposal,
};
use serde::{Deserialize, Serialize};

/// Frequencies of the response curves.
const GRID_POINTS: usize = 300;
/// Gains the noise table covers besides the checked one.
const NOISE_GAINS: usize = 5;

/// How the loop model treats Coulomb friction `F_c tanh(v / v_s)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Coulomb {
    /// Linearised at zero speed: damping F_c / v_s (right for motions slower than v_s, e.g.
    /// regulation at the set point; very stiff damping for the usual small v_s).
    #[default]
    ZeroSpeedSlope,
    /// Left out of the linear model: for speeds well above v_s it is a torque of nearly
    /// constant size ±F_c, i.e. a disturbance the NDO estimates, not a damping.
    Disturbance,
}

/// What to analyse.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Gain to check instead of the scenario's `ndo.c`.
    pub c: Option<f64>,
    /// Target bandwidth [rad/s] for a proposal.
    pub target_bandwidth_rad_s: Option<f64>,
    /// Postures the upper end of the window is taken over.
    pub postures: Postures,
    /// Coulomb friction in the linear model.
    pub coulomb: Coulomb,
}

/// The plant as the linear loop model sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantModel {
    /// Friction damping per channel (links then motors) [N m s/rad]: viscous b, plus the
    /// Coulomb slope F_c / v_s when `coulomb` is [`Coulomb::ZeroSpeedSlope`].
    pub friction_damping_nms_rad: Vec<f64>,
    /// How Coulomb friction is modelled.
    pub coulomb: Coulomb,
    /// Actuator lag time constant [s] (0 = none).
    pub lag_s: f64,
    /// Transport delay [periods].
    pub delay_periods: u32,
    /// True when `[plant.actuator] torque_limit_nm` is set: the linear model ignores it.
    pub saturation_ignored: bool,
    /// Measurement noise variance per channel [rad²] (quantisation q²/12 plus noise σ²).
    pub measurement_variance_rad2: Vec<f64>,
}

/// Whether the checked gain is admissible.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// Inside the window.
    pub admissible: bool,
    /// Why not, when not.
    pub reason: Option<String>,
}

/// A proposal, or why there is none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProposalOutcome {
    /// Requested bandwidth [rad/s].
    pub target_rad_s: f64,
    /// What the bandwidth means.
    pub basis: Basis,
    /// The proposal.
    pub proposal: Option<Proposal>,
    /// Why there is none.
    pub error: Option<String>,
}

/// Everything the tool reports (`design.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesignReport {
    /// Scenario name.
    pub scenario: String,
    /// Number of links.
    pub n_links: usize,
    /// Loop rate [Hz].
    pub rate_hz: f64,
    /// `observer.use_disturbance_estimate`.
    pub use_disturbance_estimate: bool,
    /// `ndo.compensation`.
    pub compensation: bool,
    /// The plant's parts in the linear model.
    pub plant: PlantModel,
    /// The gain checked.
    pub c: f64,
    /// True when it came from `--c`, false when from the scenario.
    pub c_from_command_line: bool,
    /// Inside the window or not.
    pub verdict: Verdict,
    /// The admissible window.
    pub window: GainWindow,
    /// NDO error-dynamics eigenvalues over the workspace at c.
    pub ndo_eigenvalues: NdoEigenRange,
    /// The loop's f → f̂ response at c (None when the loop is unstable at c).
    pub response: Option<FrequencyResponse>,
    /// The NDO alone (exact states) at c.
    pub standalone: FrequencyResponse,
    /// RMS of f̂ caused by measurement noise, for c and gains across the window (empty when the
    /// sensors are exact).
    pub noise: Vec<NoiseRow>,
    /// Poles at c.
    pub poles: Poles,
    /// Proposals for `--target-bandwidth`, one per basis.
    pub proposals: Vec<ProposalOutcome>,
    /// What the analysis assumes, in words.
    pub notes: Vec<String>,
}

impl DesignReport {
    /// `design.json` text.
    pub fn to_json(&self) -> serde_json::Result<String> {
        serde_json::to_string_pretty(self)
    }
}

/// c for the noise table: the checked one and `NOISE_GAINS` spread geometrically over the
/// window (up to 100 x the lower end when it is open at the top).
fn noise_gains(w: &GainWindow, c: f64) -> Vec<f64> {
    let lo = w.lower() * 1.25;
    let hi = w.upper.unwrap_or(100.0 * w.lower()) * 0.95;
    let mut v: Vec<f64> = (0..NOISE_GAINS)
        .map(|i| lo * (hi / lo).powf(i as f64 / (NOISE_GAINS - 1) as f64))
        .collect();
    v.push(c);
    v.sort_by(f64::total_cmp);
    v.dedup_by(|a, b| (*a / *b - 1.0).abs() < 1e-9);
    v
}

fn plant_model(s: &Scenario, coulomb: Coulomb) -> PlantModel {
    let a = &s.plant.actuator;
    PlantModel {
        friction_damping_nms_rad: arm_control::tuning::loop_model::friction_damping(s),
        coulomb,
        lag_s: a.lag_s,
        delay_periods: a.delay_periods,
        saturation_ignored: !a.torque_limit_nm.is_empty(),
        measurement_variance_rad2: measurement_variance(s),
    }
}

fn notes(s: &Scenario, plant: &PlantModel, w: &GainWindow) -> Vec<String> {
    let mut v = vec![
        "linear model of the whole discrete cycle about the set point, zero disturbance; the \
         upper end of the window is the first c where its spectral radius reaches 1"
            .to_owned(),
        format!(
            "upper end taken over {} frozen posture(s) ({:?}): plant and NDO linearised at each, \
             LQR and observer as designed",
            w.postures_checked, w.postures
        ),
    ];
    if plant.saturation_ignored {
        v.push("actuator torque limit ignored (the linear model assumes torques inside it)".into());
    }
    if plant.measurement_variance_rad2.iter().any(|v| *v > 0.0) {
        v.push(
            "quantisation modelled as white noise of variance q²/12 (holds while positions move \
             by more than a step per sample)"
                .into(),
        );
    }
    let f = &s.plant.friction;
    let has_coulomb = f
        .link_coulomb_nm
        .iter()
        .chain(&f.motor_coulomb_nm)
        .any(|f| *f > 0.0);
    if has_coulomb {
        v.push(
            "Coulomb friction linearised at zero speed (damping F_c / v_s): valid for speeds well \
             below v_s; while the arm moves faster it acts as a disturbance instead \
             (--coulomb disturbance), and the loop is less damped"
                .into(),
        );
    }
    if plant.coulomb == Coulomb::Disturbance {
        v.push(
            "Coulomb friction left out of the linear model (a disturbance for speeds well above \
             v_s): only viscous friction damps the loop"
                .into(),
        );
    }
    v
}

fn proposals(
    b: &LoopBuilder,
    w: &GainWindow,
    ws: &NdoEigenRange,
    target: Option<f64>,
) -> Vec<ProposalOutcome> {
    let Some(target) = target else {
        return Vec::new();
    };
    [Basis::LoopBandwidth, Basis::WorkspaceEigenvalue]
        .into_iter()
        .map(|basis| {
            let r = propose_c(b, w, ws, target, basis);
            ProposalOutcome {
                target_rad_s: target,
                basis,
                error: r.as_ref().err().map(ToString::to_string),
                proposal: r.ok(),
            }
        })
        .collect()
}

/// Runs the whole analysis for scenario `s` (validated) with `opts`.
///
/// The design (LQR, observer) does not depend on c, so it is made with the checked c and
/// `allow_gain_below_bound` set: a c below the bound gets a report with the reason instead of
/// the config check's error.
pub fn analyse(s: &Scenario, opts: &Options) -> Result<DesignReport, DesignError> {
    let c = opts.c.unwrap_or(s.ndo.c);
    let mut sc = s.clone();
    sc.ndo.c = c;
    sc.ndo.allow_gain_below_bound = true;
    if opts.coulomb == Coulomb::Disturbance {
        // The analysis copy only: the loop model reads friction from the scenario.
        sc.plant.friction.link_coulomb_nm.clear();
        sc.plant.friction.motor_coulomb_nm.clear();
    }
    let d = Design::new(&sc)?;
    let b = LoopBuilder::new(&sc, &d);
    let window = gain_window(&sc, &d, opts.postures);
    let verdict = match window.check(&b, c) {
        Ok(()) => Verdict {
            admissible: true,
            reason: None,
        },
        Err(e) => Verdict {
            admissible: false,
            reason: Some(e.to_string()),
        },
    };
    let m = b.at(c);
    let grid = frequency_grid(d.dt, GRID_POINTS);
    let stable = m.is_stable();
    let plant = plant_model(&sc, opts.coulomb);
    let noisy = plant.measurement_variance_rad2.iter().any(|v| *v > 0.0);
    let noise = if noisy {
        noise_gains(&window, c)
            .into_iter()
            .map(|g| NoiseRow {
                c: g,
                rms_nm: b.at(g).fhat_noise_rms(&plant.measurement_variance_rad2),
            })
            .collect()
    } else {
        Vec::new()
    };
    let ws = ndo_error_eigenvalues(&d.model, c, &d.x_op[..d.n]);
    Ok(DesignReport {
        scenario: s.name.clone(),
        n_links: d.n,
        rate_hz: s.timing.rate_hz,
        use_disturbance_estimate: s.observer.use_disturbance_estimate,
        compensation: s.ndo.compensation,
        notes: notes(&sc, &plant, &window),
        plant,
        c,
        c_from_command_line: opts.c.is_some(),
        verdict,
        proposals: proposals(&b, &window, &ws, opts.target_bandwidth_rad_s),
        window,
        ndo_eigenvalues: ws,
        response: stable.then(|| loop_response(&m, &grid)),
        standalone: standalone_response(&b, c, &grid),
        noise,
        poles: poles(&d, &m),
    })
}

fn opt(v: Option<f64>, none: &str) -> String {
    v.map_or_else(|| none.to_owned(), |x| format!("{x:.4}"))
}

fn list(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:.4}")).collect();
    format!("[{}]", items.join(", "))
}

fn render_window(out: &mut String, r: &DesignReport) {
    let w = &r.window;
    let paper_eq = if r.n_links == 2 { "32" } else { "36" };
    let open = format!("none below the scan cap {:.0}", w.cap);
    let _ = writeln!(out, "Admissible window of c at {} Hz", r.rate_hz);
    let _ = writeln!(
        out,
        "  lower end, tight bound (P of eq. 30 > 0)   {:.4}",
        w.lower_tight
    );
    let _ = writeln!(
        out,
        "  lower end, paper's bound (eq. {paper_eq})         {:.4}",
        w.lower_paper
    );
    let _ = writeln!(
        out,
        "  upper end at the set point (small signal)  {}",
        opt(w.upper_at_set_point, &open)
    );
    let posture = w.limiting_posture.as_deref().map(list).unwrap_or_default();
    let _ = writeln!(
        out,
        "  upper end over {} posture(s) ({:?})       {}{}",
        w.postures_checked,
        w.postures,
        opt(w.upper, &open),
        if w.upper.is_some() {
            format!(" (set by q_L = {posture} rad)")
        } else {
            String::new()
        }
    );
    if !w.stable_at_lower {
        let _ = writeln!(
            out,
            "  the loop is unstable at the lower end already: no admissible c"
        );
    }
    let upper = w.upper.map_or("(open)".to_owned(), |u| format!("{u:.4}"));
    let _ = writeln!(out, "  => admissible: {:.4} < c <= {upper}", w.lower_tight);
    let src = if r.c_from_command_line {
        "--c"
    } else {
        "ndo.c"
    };
    match &r.verdict.reason {
        None => {
            let _ = writeln!(out, "  c = {} ({src}): inside the window", r.c);
        }
        Some(why) => {
            let _ = writeln!(out, "  c = {} ({src}): REFUSED: {why}", r.c);
        }
    }
}

fn render_eigen(out: &mut String, r: &DesignReport) {
    let e = &r.ndo_eigenvalues;
    let _ = writeln!(
        out,
        "\nNDO error dynamics at c = {}: eigenvalues of c A M⁻¹(q) over {} posture(s) of q_2..q_n",
        r.c, e.postures
    );
    let _ = writeln!(
        out,
        "  link channels   {:.4} .. {:.4} rad/s (slowest at q_L = {}, fastest at {}){}",
        e.link_min_re,
        e.link_max_re,
        list(&e.q_at_min),
        list(&e.q_at_max),
        if e.link_max_abs_im > 0.0 {
            format!(", |imag| up to {:.4}", e.link_max_abs_im)
        } else {
            ", all real".to_owned()
        }
    );
    let at_op: Vec<f64> = e.at_operating_point.iter().map(|z| z.re).collect();
    let _ = writeln!(out, "  at the set point {} rad/s", list(&at_op));
    let _ = writeln!(
        out,
        "  motor channels  c / J_i = {} rad/s",
        list(&e.motor_rates)
    );
}

fn render_response(out: &mut String, r: &DesignReport) {
    let _ = writeln!(
        out,
        "\nEstimation bandwidth (-3 dB of |f̂/f|) at c = {}",
        r.c
    );
    let _ = writeln!(
        out,
        "  {:<10} {:>14} {:>18} {:>10}",
        "channel", "loop [rad/s]", "NDO alone [rad/s]", "DC gain"
    );
    for (i, sa) in r.standalone.channels.iter().enumerate() {
        let lp = r.response.as_ref().map(|f| &f.channels[i]);
        let _ = writeln!(
            out,
            "  {:<10} {:>14} {:>18} {:>10}",
            sa.channel,
            lp.map_or("unstable".to_owned(), |c| opt(
                c.bandwidth_rad_s,
                "> Nyquist"
            )),
            opt(sa.bandwidth_rad_s, "> Nyquist"),
            lp.map_or("-".to_owned(), |c| format!("{:.6}", c.dc_gain)),
        );
    }
}

fn render_noise(out: &mut String, r: &DesignReport) {
    let var = &r.plant.measurement_variance_rad2;
    if r.noise.is_empty() {
        let _ = writeln!(
            out,
            "\nMeasurement noise: exact sensors ([plant.sensors] off), none in f̂"
        );
        return;
    }
    let sd: Vec<String> = var.iter().map(|v| format!("{:.2e}", v.sqrt())).collect();
    let _ = writeln!(
        out,
        "\nMeasurement noise in f̂ (RMS [N m]; sensor noise SD per channel [{}] rad)",
        sd.join(", ")
    );
    let names = arm_control::tuning::channel_names(r.n_links);
    let mut head = format!("  {:>10}", "c");
    for n in &names {
        let _ = write!(head, " {n:>10}");
    }
    let _ = writeln!(out, "{head}");
    for row in &r.noise {
        let mut line = format!("  {:>10.3}", row.c);
        match &row.rms_nm {
            Some(v) => v.iter().for_each(|x| {
                let _ = write!(line, " {x:>10.4}");
            }),
            None => line.push_str("  (loop unstable)"),
        }
        let mark = if (row.c - r.c).abs() < 1e-12 {
            "  <- c"
        } else {
            ""
        };
        let _ = writeln!(out, "{line}{mark}");
    }
}

fn render_poles(out: &mut String, r: &DesignReport) {
    let fmt = |v: &[arm_control::tuning::Complex]| {
        v.iter()
            .map(|z| {
                if z.im.abs() > 0.0 {
                    format!("{:.3}{:+.3}i", z.re, z.im)
                } else {
                    format!("{:.3}", z.re)
                }
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    let p = &r.poles;
    let _ = writeln!(out, "\nPoles");
    let _ = writeln!(out, "  LQR, eig(A - B K) [rad/s]:        {}", fmt(&p.lqr));
    let _ = writeln!(
        out,
        "  observer, eig(A - L C) [rad/s]:   {}",
        fmt(&p.observer)
    );
    let decay = -p.loop_spectral_radius.ln() * r.rate_hz;
    let _ = writeln!(
        out,
        "  loop at c = {}: spectral radius {:.6} ({} states; slowest decay {:.4} rad/s)",
        r.c,
        p.loop_spectral_radius,
        p.loop_discrete.len(),
        decay
    );
}

fn render_proposals(out: &mut String, r: &DesignReport) {
    for p in &r.proposals {
        let basis = match p.basis {
            Basis::LoopBandwidth => "slowest link channel's loop bandwidth",
            Basis::WorkspaceEigenvalue => "slowest eigenvalue of c A M⁻¹ over the workspace",
        };
        let _ = match (&p.proposal, &p.error) {
            (Some(q), _) => writeln!(
                out,
                "  {basis}: c = {:.4} (reaches {:.4} rad/s)",
                q.c, q.achieved_rad_s
            ),
            (None, Some(e)) => writeln!(out, "  {basis}: none: {e}"),
            (None, None) => Ok(()),
        };
    }
}

/// The report as text for stdout.
pub fn render(r: &DesignReport) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "NDO gain design: scenario {} ({} links, {} Hz); observer uses f̂: {}; compensation: {}",
        r.scenario,
        r.n_links,
        r.rate_hz,
        if r.use_disturbance_estimate {
            "yes"
        } else {
            "no"
        },
        if r.compensation { "on" } else { "off" },
    );
    let p = &r.plant;
    let _ = writeln!(
        out,
        "Plant in the model: friction damping {} N m s/rad, actuator lag {} s, delay {} period(s){}\n",
        list(&p.friction_damping_nms_rad),
        p.lag_s,
        p.delay_periods,
        if p.saturation_ignored { ", torque limit ignored" } else { "" }
    );
    render_window(&mut out, r);
    render_eigen(&mut out, r);
    render_response(&mut out, r);
    render_noise(&mut out, r);
    render_poles(&mut out, r);
    if let Some(t) = r.proposals.first().map(|p| p.target_rad_s) {
        let _ = writeln!(out, "\nProposed c for a bandwidth of {t} rad/s");
        render_proposals(&mut out, r);
    }
    let _ = writeln!(out, "\nAssumptions");
    for n in &r.notes {
        let _ = writeln!(out, "  - {n}");
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn noise_table_spans_the_window_and_includes_the_gain() {
        let mut s = Scenario::paper_two_link();
        s.observer.use_disturbance_estimate = true;
        s.plant.sensors.link_counts_per_rev = vec![131072.0];
        let r = analyse(&s, &Options::default()).unwrap();
        let cs: Vec<f64> = r.noise.iter().map(|row| row.c).collect();
        assert_eq!(cs.len(), NOISE_GAINS + 1);
        assert!(cs.windows(2).all(|w| w[0] < w[1]) && cs.contains(&10.0));
        let upper = r.window.upper.unwrap();
        assert!(cs[0] > r.window.lower_tight && *cs.last().unwrap() < upper);
        // More gain, more noise through f̂ (link channels), and every gain is stable.
        let link1: Vec<f64> = r
            .noise
            .iter()
            .map(|row| row.rms_nm.as_ref().unwrap()[0])
            .collect();
        assert!(link1.windows(2).all(|w| w[0] < w[1]), "{link1:?}");
        // Motor encoders are exact here, link ones quantised: the variance says so.
        let v = &r.plant.measurement_variance_rad2;
        assert!(v[0] > 0.0 && v[1] > 0.0 && v[2] == 0.0 && v[3] == 0.0);
        let text = render(&r);
        assert!(
            text.contains("Measurement noise in f̂") && text.contains("<- c"),
            "{text}"
        );
    }

    #[test]
    fn render_names_both_bounds_and_the_verdict() {
        let r = analyse(&Scenario::paper_two_link(), &Options::default()).unwrap();
        let text = render(&r);
        for needle in [
            "tight bound",
            "paper's bound (eq. 32)",
            "upper end at the set point",
            "inside the window",
            "c / J_i",
            "exact sensors",
        ] {
            assert!(text.contains(needle), "missing {needle:?} in\n{text}");
        }
        // serde_json parses floats to within an ulp, not bit-exactly: compare with tolerance.
        let back: DesignReport = serde_json::from_str(&r.to_json().unwrap()).unwrap();
        assert_eq!(
            (back.c, back.n_links, back.verdict),
            (r.c, r.n_links, r.verdict.clone())
        );
        assert!((back.window.lower_tight - r.window.lower_tight).abs() < 1e-12);
        assert_eq!(back.standalone.channels.len(), 4);
    }

    #[test]
    fn a_gain_below_the_bound_gets_a_report_with_the_reason() {
        let opts = Options {
            c: Some(2.0),
            ..Options::default()
        };
        let r = analyse(&Scenario::paper_two_link(), &opts).unwrap();
        assert!(!r.verdict.admissible);
        assert!(r.verdict.reason.unwrap().contains("tight lower bound"));
    }

    #[test]
    fn coulomb_friction_is_damping_at_zero_speed_or_left_out() {
        let mut s = Scenario::paper_two_link();
        s.plant.friction.link_viscous_nms_rad = vec![0.1];
        s.plant.friction.motor_coulomb_nm = vec![1.0];
        s.plant.friction.coulomb_smoothing_rad_s = 0.01;
        let opts = Options {
            postures: Postures::SetPoint,
            ..Options::default()
        };
        let slope = analyse(&s, &opts).unwrap();
        // b + F_c / v_s: 0.1 on the links, 1.0 / 0.01 on the motors.
        assert_eq!(
            slope.plant.friction_damping_nms_rad,
            vec![0.1, 0.1, 100.0, 100.0]
        );
        assert!(slope
            .notes
            .iter()
            .any(|n| n.contains("linearised at zero speed")));
        let opts = Options {
            coulomb: Coulomb::Disturbance,
            ..opts
        };
        let dist = analyse(&s, &opts).unwrap();
        assert_eq!(
            dist.plant.friction_damping_nms_rad,
            vec![0.1, 0.1, 0.0, 0.0]
        );
        assert!(dist.notes.iter().any(|n| n.contains("left out")));
        assert_eq!(dist.plant.coulomb, Coulomb::Disturbance);
        assert_ne!(dist.poles.loop_discrete, slope.poles.loop_discrete);
    }
}
