#![allow(clippy::unwrap_used)]
//! What iceoryx2 creates for a domain is not accessible to other users of the machine: the
//! shared-memory segments, event sockets and service/node files are owner-only (0600), and
//! the directories holding them give others no access. README "Access" states this.

use std::os::unix::fs::PermissionsExt;
use std::path::Path;

use arm_service::{create_node, SampleRx, SampleTx, WaitConfig};
use shared_types::{SensorSample, TorqueCommand};

fn files_of(dir: &Path, domain: &str, out: &mut Vec<(std::path::PathBuf, u32)>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let meta = std::fs::symlink_metadata(&p).unwrap();
        if meta.is_dir() {
            files_of(&p, domain, out);
        } else if p
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with(domain))
        {
            out.push((p, meta.permissions().mode() & 0o777));
        }
    }
}

#[test]
fn shared_memory_sockets_and_service_files_are_owner_only() {
    let domain = format!("acc{}", std::process::id());
    let (node, _) = create_node(&domain, "access-test").unwrap();
    let _tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let _rx = SampleRx::<SensorSample>::open(&node, WaitConfig::default()).unwrap();
    let _cmd = SampleTx::<TorqueCommand>::open(&node).unwrap();

    let mut found = Vec::new();
    for root in ["/dev/shm", "/tmp/iceoryx2"] {
        files_of(Path::new(root), &domain, &mut found);
    }
    // Segments (data, dynamic config), event sockets, service and node files.
    assert!(
        found.len() >= 6,
        "expected the domain's resources, found {found:?}"
    );
    for (p, mode) in &found {
        assert_eq!(
            mode & 0o077,
            0,
            "{} is mode {mode:o}: others may access it",
            p.display()
        );
    }
    // As another user (when this test can switch to one): reading and writing both fail.
    if nix::unistd::geteuid().is_root() && Path::new("/usr/sbin/runuser").exists() {
        for (p, _) in &found {
            for (what, cmd) in [
                ("read", format!("cat {} >/dev/null", p.display())),
                ("write", format!("true > {}", p.display())),
            ] {
                let st = std::process::Command::new("/usr/sbin/runuser")
                    .args(["-u", "nobody", "--", "sh", "-c", &cmd])
                    .stderr(std::process::Stdio::null())
                    .status()
                    .unwrap();
                assert!(!st.success(), "user nobody could {what} {}", p.display());
            }
        }
    }
    for dir in [
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/services",
        "/tmp/iceoryx2/nodes",
    ] {
        let mode = std::fs::metadata(dir).unwrap().permissions().mode() & 0o777;
        assert_eq!(
            mode & 0o007,
            0,
            "{dir} is mode {mode:o}: others may enter it"
        );
    }
}
