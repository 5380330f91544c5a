#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Through the launcher, as users run it: another local user (`nobody`, a real process
//! started with `runuser`) has created a file of the domain before the run. The launcher
//! refuses to start, naming the file and its owner, instead of running on a doorbell the
//! other user can write (which suppressed the wake-ups and ended in a `stale_command` safe
//! stop) or failing with iceoryx2's `UnableToGenerateUniqueNodeId` (a squatted
//! `…global_mgmt`). Needs root and the user `nobody`, and fails saying so without them.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{bin_dir, launcher_in, scenario_with, serial, tmp};

fn as_nobody(script: &str) {
    assert!(
        nix::unistd::geteuid().is_root(),
        "this test must run as root: it plays the other user with `runuser -u nobody`"
    );
    let st = Command::new("runuser")
        .args(["-u", "nobody", "--", "sh", "-c", script])
        .status()
        .expect("runuser (util-linux) and the user nobody are needed for this test");
    assert!(st.success(), "as nobody: {script:?} failed: {st}");
}

/// `nobody` creates `path`, world-writable, as an attacker who wants it used would.
fn squat(path: &Path) -> Remove {
    as_nobody(&format!(
        "umask 0; head -c 128 /dev/zero > '{}'",
        path.display()
    ));
    Remove(path.to_owned())
}

struct Remove(PathBuf);
impl Drop for Remove {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn launch(name: &str, domain: &str) -> Output {
    // Like the other launcher tests: one run at a time on the 2 cores.
    let _s = serial();
    let dir = tmp(name);
    let cfg = scenario_with(&dir, 0.5, &[]);
    launcher_in(
        &bin_dir(),
        &cfg,
        &dir.join("out"),
        &["--mode", "lockstep", "--domain", domain, "--no-plots"],
    )
    .output()
    .unwrap()
}

fn assert_refused_naming(o: &Output, path: &Path) {
    let err = String::from_utf8_lossy(&o.stderr);
    eprintln!("{err}");
    assert!(!o.status.success(), "the run started on {}", path.display());
    assert!(err.contains(&path.display().to_string()), "{err}");
    assert!(err.contains("(nobody)"), "{err}");
    assert!(err.contains("owned by another user"), "{err}");
    // Nothing of ours was written into it.
    assert_eq!(std::fs::read(path).unwrap(), vec![0u8; 128]);
}

#[test]
fn a_run_refuses_a_doorbell_another_user_created() {
    let domain = format!("squat_bell_{}", std::process::id());
    let path = PathBuf::from(format!("/dev/shm/{domain}.arm_sensor.bell"));
    let _rm = squat(&path);
    let o = launch("squat-bell", &domain);
    assert_refused_naming(&o, &path);
}

#[test]
fn a_run_refuses_iceoryx2s_node_counter_another_user_created() {
    let domain = format!("squat_mgmt_{}", std::process::id());
    // Its name is fixed by the domain: learn it as anyone could, then clean up.
    let (node, _) = arm_ipc::create_node(&domain, "squat-probe").unwrap();
    drop(node);
    let name = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .find(|n| n.starts_with(&format!("{domain}.")) && n.ends_with(".global_mgmt"))
        .expect("the domain's global_mgmt file");
    arm_ipc::remove_domain_leftovers(&domain);
    let path = PathBuf::from(format!("/dev/shm/{name}"));
    let _rm = squat(&path);
    let o = launch("squat-mgmt", &domain);
    assert_refused_naming(&o, &path);
}
