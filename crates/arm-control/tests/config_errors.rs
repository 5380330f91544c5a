#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
#![allow(clippy::needless_range_loop)]
//! Bad scenarios are rejected once, with an error naming the field, value and allowed range.

use arm_control::config::{ConfigError, Scenario, PAPER_TWO_LINK_TOML};

fn edit(from: &str, to: &str) -> Result<Scenario, ConfigError> {
    assert!(
        PAPER_TWO_LINK_TOML.contains(from),
        "test edits a line that exists: {from}"
    );
    Scenario::from_toml_str(&PAPER_TWO_LINK_TOML.replacen(from, to, 1))
}

#[test]
fn shipped_paper_scenario_parses_and_validates() {
    let s = Scenario::paper_two_link();
    assert_eq!(s.n(), 2);
    assert_eq!(s.cycles(), 20_000);
    assert_eq!(s.timing.rk4_substeps, 4);
    assert_eq!(s.ndo.c, 10.0);
    let on_disk = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/paper_two_link.toml"
    ))
    .unwrap();
    assert_eq!(on_disk, PAPER_TWO_LINK_TOML);
}

#[test]
fn non_positive_mass_is_rejected_naming_the_entry() {
    let e = edit("link_mass_kg = [2.0, 2.0]", "link_mass_kg = [2.0, -1.0]").unwrap_err();
    assert_eq!(
        e,
        ConfigError::OutOfRange {
            field: "arm.link_mass_kg[1]".into(),
            value: -1.0,
            allowed: "> 0"
        }
    );
    assert!(e.to_string().contains("arm.link_mass_kg[1] = -1"));
}

#[test]
fn zero_length_and_stiffness_are_rejected() {
    let e = edit("link_length_m = [2.0, 2.0]", "link_length_m = [0.0, 2.0]").unwrap_err();
    assert!(
        matches!(e, ConfigError::OutOfRange { ref field, .. } if field == "arm.link_length_m[0]"),
        "{e}"
    );
    let e = edit(
        "joint_stiffness_nm_rad = [5000.0, 5000.0]",
        "joint_stiffness_nm_rad = [5000.0, 0.0]",
    )
    .unwrap_err();
    assert!(
        matches!(e, ConfigError::OutOfRange { ref field, .. } if field == "arm.joint_stiffness_nm_rad[1]"),
        "{e}"
    );
}

#[test]
fn nan_anywhere_is_rejected() {
    let e = edit("c = 10.0", "c = nan").unwrap_err();
    assert!(
        matches!(e, ConfigError::OutOfRange { ref field, .. } if field == "ndo.c"),
        "{e}"
    );
    let e = edit("x0 = [1.5,", "x0 = [nan,").unwrap_err();
    assert!(
        matches!(e, ConfigError::OutOfRange { ref field, .. } if field == "x0[0]"),
        "{e}"
    );
    let e = edit(
        "amplitude = 5.0, omega_rad_s = 2.0",
        "amplitude = inf, omega_rad_s = 2.0",
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("disturbance.link[0][1].amplitude"),
        "{e}"
    );
}

#[test]
fn r_not_positive_definite_is_rejected() {
    let e = edit("r_diag = [1.0, 5.0]", "r_diag = [1.0, 0.0]").unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::NotDefinite {
                required: "positive definite",
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("lqr.r_diag"));
}

#[test]
fn n_out_of_range_is_rejected() {
    let e = edit("n_links = 2", "n_links = 17").unwrap_err();
    assert!(
        matches!(e, ConfigError::OutOfRange { ref field, value, .. } if field == "arm.n_links" && value == 17.0),
        "{e}"
    );
    let e = edit("n_links = 2", "n_links = 0").unwrap_err();
    assert!(
        matches!(e, ConfigError::OutOfRange { ref field, .. } if field == "arm.n_links"),
        "{e}"
    );
}

#[test]
fn unknown_keys_are_rejected_naming_the_key() {
    let e = edit("c = 10.0", "c = 10.0\ngain = 3.0").unwrap_err();
    assert!(
        matches!(e, ConfigError::Parse(ref m) if m.contains("gain")),
        "{e}"
    );
}

#[test]
fn array_lengths_that_do_not_match_n_are_rejected() {
    let e = edit("gear_ratio = [3.0, 3.0]", "gear_ratio = [3.0]").unwrap_err();
    assert_eq!(
        e,
        ConfigError::LengthMismatch {
            field: "arm.gear_ratio".into(),
            len: 1,
            n: 2,
            expected: 2
        }
    );
    let e = edit("q_diag = [20.0, 20.0,", "q_diag = [20.0,").unwrap_err();
    assert!(
        matches!(e, ConfigError::LengthMismatch { ref field, expected: 8, .. } if field == "lqr.q_diag"),
        "{e}"
    );
}

#[test]
fn plant_overrides_are_validated_too() {
    let e = edit(
        "[plant]                                 # actual arm: empty = nominal",
        "[plant]\nlink_mass_kg = [2.0, 0.0]",
    )
    .unwrap_err();
    assert!(
        matches!(e, ConfigError::OutOfRange { ref field, .. } if field == "plant.link_mass_kg[1]"),
        "{e}"
    );
    let s = edit(
        "[plant]                                 # actual arm: empty = nominal",
        "[plant]\npayload_mass_kg = 0.5",
    )
    .unwrap();
    assert_eq!(s.actual_arm().payload_mass_kg, 0.5);
    assert_eq!(s.arm.payload_mass_kg, 0.0);
}

#[test]
fn com_beyond_link_length_is_rejected() {
    let e = edit("link_com_m = [1.0, 1.0]", "link_com_m = [1.0, 2.5]").unwrap_err();
    assert!(e.to_string().contains("arm.link_com_m[1]"), "{e}");
}
