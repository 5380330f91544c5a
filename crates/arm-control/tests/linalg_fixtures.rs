#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns
#![allow(clippy::needless_range_loop)]
//! Checks `arm_control::linalg` against SciPy reference values.
//!
//! The fixtures come from `crates/arm-control/fixtures/gen_linalg.py` (rerun with
//! `python3 crates/arm-control/fixtures/gen_linalg.py > crates/arm-control/fixtures/linalg.json`): the paper's
//! two-link linearisation (LQR of eq. 48 and the observer of eq. 49-51) and three seeded
//! random systems, each with CARE, ZOH + DARE at dt = 1 ms and expm(0.01 A).

use arm_control::linalg::{
    care, dare, eigenvalues, expm, spectral_abscissa, spectral_radius, zoh, RiccatiSolution,
};
use faer::{Mat, MatRef};
use serde_json::Value;

/// Relative tolerance on X and K (max-abs error over max-abs entry).
const RTOL: f64 = 1e-7;

fn fixtures() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/linalg.json");
    let text = std::fs::read_to_string(path).expect("read fixtures/linalg.json");
    serde_json::from_str(&text).expect("parse fixtures/linalg.json")
}

fn cases() -> Vec<Value> {
    fixtures()["cases"].as_array().expect("cases array").clone()
}

fn mat(v: &Value, key: &str) -> Mat<f64> {
    let rows = v[key].as_array().unwrap_or_else(|| panic!("{key} missing"));
    let nr = rows.len();
    let nc = rows[0].as_array().expect("row").len();
    Mat::from_fn(nr, nc, |i, j| rows[i][j].as_f64().expect("number"))
}

fn rel_err(got: MatRef<'_, f64>, want: MatRef<'_, f64>) -> f64 {
    assert_eq!((got.nrows(), got.ncols()), (want.nrows(), want.ncols()));
    (got - want).norm_max() / want.norm_max()
}

fn assert_close(name: &str, what: &str, got: MatRef<'_, f64>, want: MatRef<'_, f64>, tol: f64) {
    let e = rel_err(got, want);
    eprintln!("{name}: {what} relative error {e:.1e}");
    assert!(e <= tol, "{name}: {what} relative error {e:e} > {tol:e}");
}

fn name(c: &Value) -> String {
    c["name"].as_str().expect("name").to_owned()
}

#[test]
fn expm_matches_scipy() {
    for c in cases() {
        let a = mat(&c, "A");
        let e = expm((&a * 0.01).as_ref());
        assert_close(
            &name(&c),
            "expm(0.01 A)",
            e.as_ref(),
            mat(&c, "expm_A_0_01").as_ref(),
            1e-12,
        );
    }
}

#[test]
fn zoh_matches_scipy() {
    for c in cases() {
        let dt = c["dt"].as_f64().expect("dt");
        let (ad, bd) = zoh(mat(&c, "A").as_ref(), mat(&c, "B").as_ref(), dt);
        assert_close(&name(&c), "Ad", ad.as_ref(), mat(&c, "Ad").as_ref(), 1e-12);
        assert_close(&name(&c), "Bd", bd.as_ref(), mat(&c, "Bd").as_ref(), 1e-12);
    }
}

fn solve_care(c: &Value) -> RiccatiSolution {
    let (a, b, q, r) = (mat(c, "A"), mat(c, "B"), mat(c, "Q"), mat(c, "R"));
    let sol = care(a.as_ref(), b.as_ref(), q.as_ref(), r.as_ref()).expect("care");
    eprintln!(
        "{}: CARE residual {:.2e} after {} iterations",
        name(c),
        sol.residual,
        sol.iterations
    );
    assert!(sol.residual < 1e-9);
    assert!(spectral_abscissa((&a - &b * &sol.K).as_ref()) < 0.0);
    sol
}

#[test]
fn care_matches_scipy() {
    for c in cases() {
        let sol = solve_care(&c);
        assert_close(
            &name(&c),
            "X_care",
            sol.X.as_ref(),
            mat(&c, "X_care").as_ref(),
            RTOL,
        );
        assert_close(
            &name(&c),
            "K_care",
            sol.K.as_ref(),
            mat(&c, "K_care").as_ref(),
            RTOL,
        );
    }
}

#[test]
fn dare_of_zoh_matches_scipy() {
    for c in cases() {
        let dt = c["dt"].as_f64().expect("dt");
        let (ad, bd) = zoh(mat(&c, "A").as_ref(), mat(&c, "B").as_ref(), dt);
        let (q, r) = (mat(&c, "Q"), mat(&c, "R"));
        let sol = dare(ad.as_ref(), bd.as_ref(), q.as_ref(), r.as_ref()).expect("dare");
        eprintln!(
            "{}: DARE residual {:.2e} after {} iterations",
            name(&c),
            sol.residual,
            sol.iterations
        );
        assert!(sol.residual < 1e-9);
        assert!(spectral_radius((&ad - &bd * &sol.K).as_ref()) < 1.0);
        assert_close(
            &name(&c),
            "X_dare",
            sol.X.as_ref(),
            mat(&c, "X_dare").as_ref(),
            RTOL,
        );
        assert_close(
            &name(&c),
            "K_dare",
            sol.K.as_ref(),
            mat(&c, "K_dare").as_ref(),
            RTOL,
        );
    }
}

fn paper_case() -> Value {
    cases()
        .into_iter()
        .find(|c| c["name"] == "paper_two_link")
        .expect("paper_two_link case")
}

/// The LQR gain printed in eq. (48) of the paper (two decimals of rounding: within 0.1).
#[test]
fn paper_lqr_gain_matches_eq48() {
    let c = paper_case();
    let sol = solve_care(&c);
    let k_paper = mat(&c, "K_paper");
    for i in 0..2 {
        for j in 0..8 {
            let d = (sol.K[(i, j)] - k_paper[(i, j)]).abs();
            assert!(
                d < 0.1,
                "K[{i},{j}] = {} vs paper {}",
                sol.K[(i, j)],
                k_paper[(i, j)]
            );
        }
    }
}

/// Optimal observer of eq. (49)-(51): dual CARE with V = 1e-8 I (badly scaled).
#[test]
fn paper_observer_matches_scipy() {
    let c = paper_case();
    let (a, cm, w, v) = (mat(&c, "A"), mat(&c, "C"), mat(&c, "W"), mat(&c, "V"));
    let sol = care(a.transpose(), cm.transpose(), w.as_ref(), v.as_ref()).expect("observer care");
    eprintln!(
        "paper observer: CARE residual {:.2e} after {} iterations",
        sol.residual, sol.iterations
    );
    assert!(sol.residual < 1e-9);
    let g = &sol.K;
    assert_close(
        "observer",
        "X_obs",
        sol.X.as_ref(),
        mat(&c, "X_obs").as_ref(),
        RTOL,
    );
    assert_close(
        "observer",
        "G_obs",
        g.as_ref(),
        mat(&c, "G_obs").as_ref(),
        RTOL,
    );
    let closed = &a - g.transpose() * &cm;
    let poles = eigenvalues(closed.as_ref());
    assert!(spectral_abscissa(closed.as_ref()) < 0.0);
    // Observer poles are expected around |λ| ≈ 270 rad/s.
    for (re, im) in poles {
        let r = re.hypot(im);
        assert!(
            re < -100.0 && (200.0..350.0).contains(&r),
            "pole {re} + {im}i"
        );
    }
}
