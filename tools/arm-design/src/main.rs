//! `arm-design`: the NDO gain design tool (`scripts/design.sh`). Prints the design report of
//! a scenario, writes `design.json` and `ndo_response.png` to the output folder.
//!
//! Exit status: 0 when the checked gain is inside the admissible window, 2 when it is not (the
//! reason on stderr; the report is still written), 1 on any other error.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use arm_control::config::Scenario;
use arm_control::tuning::Postures;
use arm_design::plot::plot_response;
use arm_design::report::{analyse, render, Coulomb, Options};
use clap::{Parser, ValueEnum};

/// Which frozen postures the window's upper end is taken over.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum PostureArg {
    /// The set point only (small-signal limit).
    SetPoint,
    /// The straight path from the initial posture to the set point.
    Path,
    /// A grid over the whole workspace.
    Workspace,
}

impl From<PostureArg> for Postures {
    fn from(p: PostureArg) -> Self {
        match p {
            PostureArg::SetPoint => Postures::SetPoint,
            PostureArg::Path => Postures::Path,
            PostureArg::Workspace => Postures::Workspace,
        }
    }
}

/// How the loop model treats Coulomb friction.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum CoulombArg {
    /// Linearised at zero speed (damping F_c / v_s): small motions, regulation.
    Damping,
    /// Left out (a disturbance for the NDO): motions faster than v_s.
    Disturbance,
}

/// NDO gain design: the admissible window of c (Lyapunov lower bounds, the sampled loop's
/// stability limit), NDO error-dynamics eigenvalues, estimation bandwidth and frequency
/// response per channel, measurement noise per gain, LQR / observer / loop poles, and a
/// proposed c for a target bandwidth.
#[derive(Debug, Parser)]
#[command(name = "arm-design", version)]
struct Args {
    /// Scenario (TOML; default: the paper's two-link scenario).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,

    /// Check this NDO gain instead of the scenario's `ndo.c` (exit status 2 if outside the
    /// window).
    #[arg(long, value_name = "VALUE")]
    c: Option<f64>,

    /// Propose the smallest admissible c whose slowest link channel reaches this bandwidth.
    #[arg(long, value_name = "RAD_S")]
    target_bandwidth: Option<f64>,

    /// Frozen postures the upper end of the window is taken over.
    #[arg(long, value_enum, default_value = "path")]
    postures: PostureArg,

    /// Coulomb friction in the linear loop model.
    #[arg(long, value_enum, default_value = "damping")]
    coulomb: CoulombArg,

    /// Output folder for design.json and ndo_response.png.
    #[arg(long, value_name = "DIR", default_value = "out/design")]
    out: PathBuf,

    /// Do not draw ndo_response.png.
    #[arg(long)]
    no_plots: bool,
}

fn run(args: &Args) -> Result<bool> {
    let s = Scenario::load(args.config.as_deref()).context("loading the scenario")?;
    let opts = Options {
        c: args.c,
        target_bandwidth_rad_s: args.target_bandwidth,
        postures: args.postures.into(),
        coulomb: match args.coulomb {
            CoulombArg::Damping => Coulomb::ZeroSpeedSlope,
            CoulombArg::Disturbance => Coulomb::Disturbance,
        },
    };
    let r = analyse(&s, &opts).context("designing the estimator and controller")?;
    print!("{}", render(&r));
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let json = args.out.join("design.json");
    std::fs::write(&json, r.to_json()?).with_context(|| format!("writing {}", json.display()))?;
    println!("\nwrote {}", json.display());
    if !args.no_plots {
        let png = args.out.join("ndo_response.png");
        let title = format!(
            "NDO estimation response, {} at c = {} ({} Hz)",
            r.scenario, r.c, r.rate_hz
        );
        plot_response(&png, r.response.as_ref(), &r.standalone, &title)
            .with_context(|| format!("drawing {}", png.display()))?;
        println!("wrote {}", png.display());
    }
    if let Some(why) = &r.verdict.reason {
        eprintln!("arm-design: c = {} refused: {why}", r.c);
    }
    Ok(r.verdict.admissible)
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(2),
        Err(e) => {
            eprintln!("arm-design: {e:#}");
            ExitCode::FAILURE
        }
    }
}
