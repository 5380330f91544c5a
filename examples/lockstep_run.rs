//! A lockstep run of the paper's two-link scenario through the three processes, started and
//! read from Rust: `arm-launch` (built next to this example's folder) runs it into a
//! temporary folder, and the run's `summary.json` is read back typed. Lockstep runs are
//! deterministic: the same scenario gives the same `run.csv`, byte for byte.
//!
//! `cargo build --bins --examples && target/debug/examples/lockstep-run [CYCLES]`

use std::path::PathBuf;
use std::process::Command;

use anyhow::{bail, Context, Result};

fn main() -> Result<()> {
    let cycles: u64 = match std::env::args().nth(1) {
        Some(c) => c.parse().context("CYCLES must be a number")?,
        None => 2000,
    };
    // target/<profile>/examples/lockstep-run → target/<profile>/arm-launch
    let exe = std::env::current_exe()?;
    let bin_dir = exe
        .parent()
        .and_then(|d| d.parent())
        .context("locating the build folder")?;
    let launcher = bin_dir.join("arm-launch");
    if !launcher.exists() {
        bail!(
            "{} missing: run `cargo build --bins` first",
            launcher.display()
        );
    }
    let out: PathBuf = std::env::temp_dir().join(format!("lockstep-run-{}", std::process::id()));
    let status = Command::new(&launcher)
        .args(["--mode", "lockstep", "--ndo", "on", "--no-plots"])
        .args(["--cycles", &cycles.to_string(), "--domain"])
        .arg(format!("example{}", std::process::id()))
        .arg("--out")
        .arg(&out)
        .status()
        .with_context(|| format!("starting {}", launcher.display()))?;
    if !status.success() {
        bail!("arm-launch failed ({status}); logs in {}", out.display());
    }
    let text = std::fs::read_to_string(out.join("ndo_on").join("summary.json"))?;
    let summary: serde_json::Value = serde_json::from_str(&text)?;
    println!(
        "{} cycles, completed: {}, steady-state error per link [rad]: {}",
        summary["cycles"], summary["completed"], summary["steady_state_error_rad"]
    );
    println!(
        "run.csv, timing.csv, summary.json in {}",
        out.join("ndo_on").display()
    );
    Ok(())
}
