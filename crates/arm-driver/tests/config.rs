//! `DriverConfig` refuses what the math crate's `Scenario::validate` refuses in the fields a
//! driver reads, with the same message, and reads the same values from the same file.
#![allow(clippy::unwrap_used)]

use arm_control::config::Scenario;
use arm_driver::{DriverConfig, PAPER_TWO_LINK_TOML};

/// Each one field of the paper scenario made invalid in a way only that field's check sees.
const BROKEN: &[(&str, &str)] = &[
    ("rate_hz = 1000.0", "rate_hz = 0.5"),
    ("rate_hz = 1000.0", "rate_hz = 2e5"),
    ("duration_s = 20.0", "duration_s = 0.0"),
    ("duration_s = 20.0", "duration_s = 2e6"),
    (
        "torque_limit_nm = [2000.0]",
        "torque_limit_nm = [2000.0, -1.0]",
    ),
    (
        "torque_limit_nm = [2000.0]",
        "torque_limit_nm = [2000.0, 1.0, 1.0]",
    ),
    ("torque_limit_nm = [2000.0]", "torque_limit_nm = [0.0]"),
    (
        "position_limit_rad = [6.3]",
        "position_limit_rad = [6.3, nan]",
    ),
    ("position_limit_rad = [6.3]", "position_limit_rad = []"),
    (
        "command_timeout_periods = 20",
        "command_timeout_periods = 0",
    ),
];

#[test]
fn the_driver_refuses_its_fields_with_the_scenarios_messages() {
    for (from, to) in BROKEN {
        assert!(PAPER_TWO_LINK_TOML.contains(from), "{from}");
        let text = PAPER_TWO_LINK_TOML.replace(from, to);
        let want = Scenario::from_toml_str(&text).unwrap_err().to_string();
        let got = DriverConfig::from_toml_str(&text).unwrap_err().to_string();
        assert_eq!(got, want, "{to}");
    }
}

#[test]
fn the_link_count_is_refused_alike() {
    // `n_links` is checked first by both, before any per-link list.
    for n in ["0", "17"] {
        let text = PAPER_TWO_LINK_TOML.replace("n_links = 2", &format!("n_links = {n}"));
        let want = Scenario::from_toml_str(&text).unwrap_err().to_string();
        let got = DriverConfig::from_toml_str(&text).unwrap_err().to_string();
        assert_eq!(got, want);
    }
}

#[test]
fn the_driver_reads_what_the_scenario_says() {
    let text = PAPER_TWO_LINK_TOML
        .replace("rate_hz = 1000.0", "rate_hz = 500.0")
        .replace(
            "position_limit_rad = [6.3]",
            "position_limit_rad = [1.0, 2.0]",
        )
        .replace("over_limit = \"reject\"", "over_limit = \"clamp\"");
    let s = Scenario::from_toml_str(&text).unwrap();
    let d = DriverConfig::from_toml_str(&text).unwrap();
    assert_eq!(d.n(), s.n());
    assert_eq!(d.dt(), s.dt());
    assert_eq!(d.cycles(), s.cycles());
    assert_eq!(d.rate_hz(), s.timing.rate_hz);
    assert_eq!(d.safety(), &s.safety);
    assert_eq!(d.torque_limit(), s.torque_limit());
    assert_eq!(d.position_limit(), s.position_limit());
    assert_eq!(
        DriverConfig::load(None).unwrap().cycles(),
        Scenario::paper_two_link().cycles()
    );
}
