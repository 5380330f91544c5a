//! One domain, one launch: an exclusive `flock` on `/dev/shm/arm-launch.<domain>.lock`,
//! held for the launcher's lifetime. Two launches in one domain would share iceoryx2's
//! services and doorbells and break each other; the second is refused, naming the domain
//! and the holder's pid.
//!
//! The lock's descriptor is inherited by the processes the launcher starts, so a domain is
//! also taken while processes of a launcher that died are still shutting down. `flock` is
//! released by the kernel when the last holder exits, however it exits: a killed launcher
//! leaves a file, never a held lock. The file is never removed (unlinking a lock file
//! another process is about to lock would give two holders). It is created owner-only and
//! refused if another user owns it, so another local user cannot squat a domain's lock.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use nix::errno::Errno;
use nix::fcntl::{fcntl, FcntlArg, FdFlag, Flock, FlockArg, OFlag};

/// Where the domains' lock files live: tmpfs (cleared at boot, like iceoryx2's files).
const LOCK_DIR: &str = "/dev/shm";

/// Why the domain could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another launch holds the domain.
    #[error(
        "domain `{domain}` is in use by another arm-launch (pid {holder}{dead}); wait for it \
         to finish or choose another --domain (lock {path})"
    )]
    Busy {
        domain: String,
        /// The pid the holder wrote, `?` if unreadable.
        holder: String,
        /// Set when that launcher is gone but processes it started still hold the lock.
        dead: &'static str,
        path: PathBuf,
    },
    /// The lock file is not ours (another user created it) or not owner-only.
    #[error(
        "lock file {path} of domain `{domain}` is owned by uid {owner} with mode {mode:o}, \
         not by this user (uid {me}) and owner-only: refusing to share the domain; remove it \
         or choose another --domain"
    )]
    Foreign {
        domain: String,
        path: PathBuf,
        owner: u32,
        mode: u32,
        me: u32,
    },
    /// The file could not be opened or locked.
    #[error("domain `{domain}`: lock file {path}: {source}")]
    Io {
        domain: String,
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The held lock of one domain (released when dropped, or when this process and every
/// process it started have exited).
#[derive(Debug)]
pub struct DomainLock {
    _file: Flock<File>,
}

/// The lock file of `domain`.
pub fn lock_path(domain: &str) -> PathBuf {
    Path::new(LOCK_DIR).join(format!("arm-launch.{domain}.lock"))
}

/// How long a refused launch waits for the holder to write its pid: the holder writes it
/// right after taking the lock, so an empty file means it has not been scheduled since.
const HOLDER_PID_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// The pid the lock's holder wrote, read again until it is there (the holder truncates the
/// file and writes its pid after its `flock` succeeds, so a refused launch can look in that
/// window), at most [`HOLDER_PID_WAIT`].
fn holder_pid(file: &mut std::fs::File) -> Option<i32> {
    let t0 = std::time::Instant::now();
    loop {
        let mut text = String::new();
        let _ = file.seek(SeekFrom::Start(0));
        let _ = file.read_to_string(&mut text);
        // A whole line: the pid and its newline are written together, the newline last.
        let pid = text
            .strip_suffix('\n')
            .and_then(|p| p.trim().parse::<i32>().ok());
        if pid.is_some() || t0.elapsed() > HOLDER_PID_WAIT {
            return pid;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// Takes `domain`'s lock without waiting, writing this process's pid into it.
pub fn lock_domain(domain: &str) -> Result<DomainLock, LockError> {
    lock_at(domain, &lock_path(domain))
}

fn lock_at(domain: &str, path: &Path) -> Result<DomainLock, LockError> {
    let io = |source: std::io::Error| LockError::Io {
        domain: domain.to_owned(),
        path: path.to_owned(),
        source,
    };
    // No symlinks: a link planted in the shared directory must not redirect our writes.
    let file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(0o600)
        .custom_flags(OFlag::O_NOFOLLOW.bits())
        .open(path)
        .map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    let me = nix::unistd::geteuid().as_raw();
    if meta.uid() != me || meta.mode() & 0o077 != 0 {
        return Err(LockError::Foreign {
            domain: domain.to_owned(),
            path: path.to_owned(),
            owner: meta.uid(),
            mode: meta.mode() & 0o7777,
            me,
        });
    }
    let mut lock = match Flock::lock(file, FlockArg::LockExclusiveNonblock) {
        Ok(l) => l,
        Err((mut file, Errno::EWOULDBLOCK)) => {
            let pid = holder_pid(&mut file);
            let gone = pid.is_some_and(|p| {
                nix::sys::signal::kill(nix::unistd::Pid::from_raw(p), None) == Err(Errno::ESRCH)
            });
            return Err(LockError::Busy {
                domain: domain.to_owned(),
                holder: pid.map_or_else(|| "?".to_owned(), |p| p.to_string()),
                dead: if gone {
                    ", which has died; processes it started still run"
                } else {
                    ""
                },
                path: path.to_owned(),
            });
        }
        Err((_, e)) => return Err(io(e.into())),
    };
    lock.set_len(0).map_err(io)?;
    lock.seek(SeekFrom::Start(0)).map_err(io)?;
    // One write of the whole line, so a reader sees no pid or all of it.
    lock.write_all(format!("{}\n", std::process::id()).as_bytes())
        .map_err(io)?;
    // Inherited by the children (see the module docs): clear close-on-exec.
    fcntl(lock.as_raw_fd(), FcntlArg::F_SETFD(FdFlag::empty())).map_err(|e| io(e.into()))?;
    Ok(DomainLock { _file: lock })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_naming_the_domain_and_the_holder() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.lock");
        let held = lock_at("dom", &p).unwrap();
        let e = lock_at("dom", &p).unwrap_err().to_string();
        let me = std::process::id();
        assert!(
            e.contains(&format!(
                "domain `dom` is in use by another arm-launch (pid {me})"
            )),
            "{e}"
        );
        drop(held);
        let again = lock_at("dom", &p);
        assert!(again.is_ok(), "{again:?}");
    }

    #[test]
    fn a_lock_file_open_to_others_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("y.lock");
        std::fs::write(&p, "").unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o666)).unwrap();
        let e = lock_at("dom", &p).unwrap_err();
        assert!(matches!(e, LockError::Foreign { .. }), "{e}");
        assert!(e.to_string().contains("mode 666"), "{e}");
    }

    #[test]
    fn a_symlink_is_not_followed() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("target");
        std::fs::write(&target, "keep").unwrap();
        let p = d.path().join("z.lock");
        std::os::unix::fs::symlink(&target, &p).unwrap();
        assert!(matches!(
            lock_at("dom", &p).unwrap_err(),
            LockError::Io { .. }
        ));
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep");
    }
}
