#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Another local user (`nobody`, in a real process started with `runuser`) creates files of
//! a domain before our processes do: a doorbell, and iceoryx2's node counter
//! (`…global_mgmt`). Neither may be adopted; each is refused with an error that names the
//! file and its owner (`docs/shared-memory-access.md`).
//!
//! These tests need root (to run the attacker as `nobody`) and the user `nobody`; without
//! them they fail, saying so, rather than pass without testing anything.

mod common;

use std::path::PathBuf;
use std::process::Command;

use arm_ipc::{create_node, doorbell_name, EndpointOpenError, NodeSetupError, SampleTx};
use common::TestDomain;
use shared_types::{Contract, SensorSample};

/// Runs `script` with `sh -c` as user `nobody`, and requires it to succeed.
fn as_nobody(script: &str) {
    assert!(
        nix::unistd::geteuid().is_root(),
        "this test must run as root: it plays the other user with `runuser -u nobody`"
    );
    assert!(
        nix::unistd::User::from_name("nobody").unwrap().is_some(),
        "this test needs the user nobody"
    );
    let st = Command::new("runuser")
        .args(["-u", "nobody", "--", "sh", "-c", script])
        .status()
        .expect("runuser (util-linux) must be installed for this test");
    assert!(st.success(), "as nobody: {script:?} failed: {st}");
}

fn nobody_uid() -> u32 {
    nix::unistd::User::from_name("nobody")
        .unwrap()
        .expect("user nobody")
        .uid
        .as_raw()
}

/// The file `nobody` creates: world-writable, as an attacker who wants us to use it would.
fn squat(path: &std::path::Path) {
    as_nobody(&format!(
        "umask 0; head -c 128 /dev/zero > '{}'",
        path.display()
    ));
    use std::os::unix::fs::MetadataExt;
    assert_eq!(std::fs::metadata(path).unwrap().uid(), nobody_uid());
}

/// Removes a squatted file at the end (root may; our own cleanup leaves others' files).
struct Remove(PathBuf);
impl Drop for Remove {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[test]
fn a_doorbell_created_by_another_user_is_refused_not_adopted() {
    let guard = TestDomain::new("squat-bell");
    let domain = guard.name();
    let (node, _) = create_node(domain, "squat-victim").unwrap();
    // After the node exists (so the pre-start scan has passed): the doorbell's own check.
    let path = PathBuf::from(format!(
        "/dev/shm/{}",
        doorbell_name(&node, SensorSample::SERVICE)
    ));
    let _rm = Remove(path.clone());
    squat(&path);

    let err = match SampleTx::<SensorSample>::open(&node) {
        Err(e @ EndpointOpenError::Doorbell { .. }) => e.to_string(),
        Err(other) => panic!("expected the doorbell to be refused, got {other}"),
        Ok(_) => panic!(
            "{} of user nobody was adopted as the sensor doorbell",
            path.display()
        ),
    };
    eprintln!("{err}");
    assert!(err.contains(&path.display().to_string()), "{err}");
    assert!(err.contains("(nobody)"), "{err}");
    assert!(err.contains("owned by another user"), "{err}");
    // Nothing of ours was written into it.
    assert_eq!(std::fs::read(&path).unwrap(), vec![0u8; 128]);

    // A process that starts now is stopped earlier, by the domain scan, with the same names.
    drop(node);
    match create_node(domain, "squat-late") {
        Err(e @ NodeSetupError::Squatted { .. }) => {
            let msg = e.to_string();
            assert!(msg.contains(&path.display().to_string()), "{msg}");
            assert!(msg.contains("(nobody)"), "{msg}");
        }
        Err(other) => panic!("expected Squatted, got {other}"),
        Ok(_) => panic!("a node was created in a domain with nobody's doorbell"),
    }
}

/// iceoryx2's node counter has a name fixed by the domain alone; a file of that name made
/// by another user stopped every run of the domain with `UnableToGenerateUniqueNodeId`.
#[test]
fn iceoryx2s_node_counter_created_by_another_user_is_reported_by_name_and_owner() {
    let guard = TestDomain::new("squat-mgmt");
    let domain = guard.name();
    // Learn the name as any user could: from a run of the same domain (then clean up).
    let (node, _) = create_node(domain, "squat-probe").unwrap();
    drop(node);
    let name = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .find(|n| n.starts_with(&format!("{domain}.")) && n.ends_with(".global_mgmt"))
        .expect("the domain's global_mgmt file");
    arm_ipc::remove_domain_leftovers(domain);
    let path = PathBuf::from(format!("/dev/shm/{name}"));
    assert!(!path.exists(), "cleanup left {}", path.display());
    let _rm = Remove(path.clone());
    squat(&path);

    match create_node(domain, "squat-victim") {
        Err(e @ NodeSetupError::Squatted { .. }) => {
            let msg = e.to_string();
            eprintln!("{msg}");
            assert!(msg.contains(&path.display().to_string()), "{msg}");
            assert!(msg.contains("(nobody)"), "{msg}");
            assert!(msg.contains("rm -r"), "{msg}");
        }
        Err(other) => panic!("expected Squatted naming {}, got {other}", path.display()),
        Ok(_) => panic!("a node was created on nobody's global_mgmt"),
    }
    // Our cleanup does not quietly remove the evidence; and the file is still nobody's.
    arm_ipc::remove_domain_leftovers(domain);
    assert!(path.exists());
    assert_eq!(std::fs::read(&path).unwrap(), vec![0u8; 128]);
    // Once it is removed, the domain works again.
    drop(_rm);
    let (node, _) = create_node(domain, "squat-after").unwrap();
    drop(node);
}
