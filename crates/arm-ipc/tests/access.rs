#![allow(clippy::unwrap_used, clippy::expect_used)]
//! What iceoryx2 and the stack create for a domain is not accessible to other users of the
//! machine: the shared-memory segments, doorbells, event sockets and service/node files are
//! owner-only (0600 or less), and the directories holding them give others no access (or,
//! where others may create files, as in a `1777` root, cannot be changed by them). README
//! "Access" states this; `docs/shared-memory-access.md` says what it does not cover.
//!
//! Every kind of file is created: sample services with a doorbell, an event listener and
//! notifier (the `Event` wait), and `arm/params` with a server, a client, one request and
//! its answer (the request-response connections). User `nobody` then tries to read and to
//! write each file in a real process (`runuser`). This test needs root and the user
//! `nobody`; without them it fails, saying so, rather than skip its point.

mod common;

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use arm_ipc::{create_node, SampleRx, SampleTx, WaitConfig, WaitStrategy};
use common::TestDomain;
use shared_types::params::{
    open_param_changes_service, open_params_service, open_params_wake_service, ParamOp,
    ParamRequest, ParamResponse,
};
use shared_types::{SensorSample, TorqueCommand};

fn files_of(dir: &Path, prefix: &str, out: &mut Vec<(std::path::PathBuf, u32)>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let meta = std::fs::symlink_metadata(&p).unwrap();
        if meta.is_dir() {
            files_of(&p, prefix, out);
        } else if p
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with(prefix))
        {
            out.push((p, meta.permissions().mode() & 0o7777));
        }
    }
}

/// The preconditions of the `nobody` step: fail loudly when they are missing.
fn require_root_and_nobody() {
    assert!(
        nix::unistd::geteuid().is_root(),
        "access.rs must run as root: it checks what user nobody can do (run it as root, e.g. \
         in CI, which runs as root)"
    );
    assert!(
        nix::unistd::User::from_name("nobody").unwrap().is_some(),
        "access.rs needs the user nobody"
    );
    assert!(
        Command::new("runuser")
            .args(["-u", "nobody", "--", "true"])
            .status()
            .expect("access.rs needs runuser (util-linux)")
            .success(),
        "runuser -u nobody -- true failed"
    );
}

#[test]
fn no_file_of_a_domain_is_readable_or_writable_by_another_user() {
    require_root_and_nobody();
    let guard = TestDomain::new("access");
    let domain = guard.name();
    let (node, _) = create_node(domain, "access-test").unwrap();
    // Samples with doorbells; the Event wait adds the event service's listener.
    let mut tx = SampleTx::<SensorSample>::open(&node).unwrap();
    let _rx = SampleRx::<SensorSample>::open(&node, WaitConfig::new(WaitStrategy::Event)).unwrap();
    let _cmd = SampleTx::<TorqueCommand>::open(&node).unwrap();
    let _cmd_rx =
        SampleRx::<TorqueCommand>::open(&node, WaitConfig::new(WaitStrategy::Futex)).unwrap();
    tx.send_with(|s| *s = SensorSample::default()).unwrap();
    // arm/params: server, client, wake listener and notifier, the changes' publisher, and
    // one request answered, so that both request-response connections exist.
    let params = open_params_service(&node).unwrap();
    let server = params.server_builder().create().unwrap();
    let client = params.client_builder().create().unwrap();
    let wake = open_params_wake_service(&node).unwrap();
    let _listener = wake.listener_builder().create().unwrap();
    let notifier = wake.notifier_builder().create().unwrap();
    let _changes = open_param_changes_service(&node)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let pending = client.send_copy(ParamRequest::new(ParamOp::Get)).unwrap();
    notifier.notify().unwrap();
    let guard_deadline = Instant::now() + Duration::from_secs(30); // a hang guard only
    let active = loop {
        if let Some(a) = server.receive().unwrap() {
            break a;
        }
        assert!(Instant::now() < guard_deadline, "the request never arrived");
        std::thread::sleep(Duration::from_millis(1));
    };
    active.send_copy(ParamResponse::default()).unwrap();
    while pending.receive().unwrap().is_none() {
        assert!(Instant::now() < guard_deadline, "the answer never arrived");
        std::thread::sleep(Duration::from_millis(1));
    }

    let prefix = format!("{domain}.");
    let mut found = Vec::new();
    for root in ["/dev/shm", "/tmp/iceoryx2"] {
        files_of(Path::new(root), &prefix, &mut found);
    }
    let has = |suffix: &str| {
        found
            .iter()
            .any(|(p, _)| p.to_string_lossy().ends_with(suffix))
    };
    for kind in [
        ".bell",
        ".data",
        ".dynamic",
        ".connection",
        ".event",
        ".event_mgmt",
        ".service",
        ".details",
        ".global_mgmt",
        ".node_monitor",
    ] {
        assert!(has(kind), "no {kind} file among the domain's: {found:#?}");
    }
    let me = nix::unistd::geteuid().as_raw();
    for (p, mode) in &found {
        assert_eq!(
            mode & 0o077,
            0,
            "{} is mode {mode:04o}: others may access it",
            p.display()
        );
        assert_eq!(
            std::fs::symlink_metadata(p).unwrap().uid(),
            me,
            "{} is not ours",
            p.display()
        );
    }
    // As another user, in a real process: reading and writing both fail, for every file.
    for (p, _) in &found {
        for (what, cmd) in [
            ("read", format!("cat '{}' >/dev/null", p.display())),
            ("write", format!("printf x >> '{}'", p.display())),
        ] {
            let st = Command::new("runuser")
                .args(["-u", "nobody", "--", "sh", "-c", &cmd])
                .stderr(std::process::Stdio::null())
                .status()
                .unwrap();
            assert!(!st.success(), "user nobody could {what} {}", p.display());
        }
    }
    // The service and node directories give others no access; the root may be a `1777`
    // directory of root's (a private tmpfs, like /tmp), but then others cannot remove or
    // rename what is ours in it.
    for dir in ["/tmp/iceoryx2/services", "/tmp/iceoryx2/nodes"] {
        let mode = std::fs::metadata(dir).unwrap().permissions().mode() & 0o7777;
        assert_eq!(
            mode & 0o007,
            0,
            "{dir} is mode {mode:04o}: others may enter it"
        );
    }
    let root = std::fs::symlink_metadata("/tmp/iceoryx2").unwrap();
    assert!(root.uid() == 0 || root.uid() == me);
    assert!(
        root.mode() & 0o002 == 0 || root.mode() & 0o1000 != 0,
        "/tmp/iceoryx2 is mode {:04o}: others may remove our files",
        root.mode() & 0o7777
    );
}
