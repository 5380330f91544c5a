//! Who may do what through the bridge: `arm-bridge --access FILE`.
//!
//! ```toml
//! # zenoh's user/password dictionary, one `user:password` per line; relative to this file.
//! # It must be readable by its owner only.
//! users_file = "bridge-users.txt"
//! # May receive the telemetry (sensor, estimate, command, events, motion, summary).
//! telemetry = ["viewer"]
//! # May also read and change live parameters and give goals (implies telemetry).
//! command = ["operator"]
//! ```
//!
//! zenoh checks the password when a session connects (no password, no session) and the
//! access-control list on every message: everything is denied unless a rule allows it, so a
//! user of neither list can connect but receives nothing, and a telemetry user's query on
//! `arm/<domain>/params` is dropped at the bridge's ingress (and counted, [`crate::refusals`]).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use serde_json::{json, Value};
use shared_types::remote::{key, Leaf};

/// Why an access file was refused.
#[derive(Debug, thiserror::Error)]
pub enum AccessError {
    /// Unreadable.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not valid TOML or unknown keys.
    #[error("{path}: {msg}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Why.
        msg: String,
    },
    /// A rule about the contents.
    #[error("{path}: {msg}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Why.
        msg: String,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AccessFile {
    users_file: PathBuf,
    #[serde(default)]
    telemetry: Vec<String>,
    #[serde(default)]
    command: Vec<String>,
}

/// A checked access file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Access {
    /// zenoh's dictionary (absolute).
    pub users_file: PathBuf,
    /// Telemetry only.
    pub telemetry: BTreeSet<String>,
    /// Telemetry and commands.
    pub command: BTreeSet<String>,
}

impl Access {
    /// Reads and checks `path`: the users file exists, is the owner's alone and names every
    /// listed user; at least one user is listed.
    pub fn load(path: &Path) -> Result<Self, AccessError> {
        let io = |source| AccessError::Io {
            path: path.to_owned(),
            source,
        };
        let invalid = |msg: String| AccessError::Invalid {
            path: path.to_owned(),
            msg,
        };
        let body = std::fs::read_to_string(path).map_err(io)?;
        let f: AccessFile = toml::from_str(&body).map_err(|e| AccessError::Parse {
            path: path.to_owned(),
            msg: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let users_file = std::path::absolute(base.join(&f.users_file)).map_err(io)?;
        let known = read_users(&users_file).map_err(invalid)?;
        let (telemetry, command): (BTreeSet<_>, BTreeSet<_>) = (
            f.telemetry.into_iter().collect(),
            f.command.into_iter().collect(),
        );
        if telemetry.is_empty() && command.is_empty() {
            return Err(invalid(
                "names no user in `telemetry` or `command`: nobody could use the bridge".into(),
            ));
        }
        if let Some(u) = telemetry.union(&command).find(|u| !known.contains(*u)) {
            return Err(invalid(format!(
                "user {u:?} is not in {}",
                users_file.display()
            )));
        }
        Ok(Self {
            users_file,
            telemetry,
            command,
        })
    }

    /// zenoh's `access_control` section for `domain`: deny by default; telemetry users and
    /// command users may subscribe to the telemetry keys and receive them and the bridge's
    /// liveliness; command users may also query `arm/<domain>/params` and get its replies.
    pub fn acl(&self, domain: &str) -> Value {
        let telemetry_keys: Vec<String> = Leaf::ALL
            .iter()
            .filter(|l| l.is_telemetry())
            .map(|l| key(domain, *l))
            .collect();
        let viewers: Vec<&String> = self.telemetry.union(&self.command).collect();
        let mut subjects = vec![json!({ "id": "viewers", "usernames": viewers })];
        let mut policies = vec![json!({ "rules": ["telemetry"], "subjects": ["viewers"] })];
        if !self.command.is_empty() {
            subjects.push(json!({ "id": "operators", "usernames": self.command }));
            policies.push(json!({ "rules": ["command"], "subjects": ["operators"] }));
        }
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": [
                {
                    "id": "telemetry",
                    "permission": "allow",
                    "flows": ["ingress", "egress"],
                    "messages": ["put", "declare_subscriber", "liveliness_token",
                                 "declare_liveliness_subscriber", "liveliness_query"],
                    "key_exprs": telemetry_keys,
                },
                {
                    "id": "command",
                    "permission": "allow",
                    "flows": ["ingress", "egress"],
                    "messages": ["query", "reply", "declare_queryable"],
                    "key_exprs": [key(domain, Leaf::Params)],
                },
            ],
            "subjects": subjects,
            "policies": policies,
        })
    }
}

/// The user names of zenoh's dictionary `path`, refusing a file others may read.
fn read_users(path: &Path) -> Result<BTreeSet<String>, String> {
    use std::os::unix::fs::MetadataExt;
    let meta = std::fs::metadata(path).map_err(|e| format!("{}: {e}", path.display()))?;
    if meta.mode() & 0o077 != 0 {
        return Err(format!(
            "{} holds passwords and is readable by others (mode {:o}): chmod 600 it",
            path.display(),
            meta.mode() & 0o777
        ));
    }
    let body = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut users = BTreeSet::new();
    for (i, line) in body
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        match line.split_once(':') {
            Some((u, p)) if !u.is_empty() && !p.is_empty() => {
                users.insert(u.to_owned());
            }
            _ => {
                return Err(format!(
                    "{} line {}: not `user:password`",
                    path.display(),
                    i + 1
                ))
            }
        }
    }
    Ok(users)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn files(users: &str, mode: u32, access: &str) -> (tempfile::TempDir, PathBuf) {
        let d = tempfile::tempdir().unwrap();
        let u = d.path().join("users.txt");
        std::fs::write(&u, users).unwrap();
        std::fs::set_permissions(&u, std::fs::Permissions::from_mode(mode)).unwrap();
        let a = d.path().join("access.toml");
        std::fs::write(&a, access).unwrap();
        (d, a)
    }

    const ACCESS: &str =
        "users_file = \"users.txt\"\ntelemetry = [\"viewer\"]\ncommand = [\"op\"]\n";

    #[test]
    fn a_good_file_gives_a_deny_by_default_acl_that_zenoh_takes() {
        let (_d, a) = files("viewer:v1\nop:o1\n", 0o600, ACCESS);
        let acc = Access::load(&a).unwrap();
        assert!(acc.users_file.is_absolute());
        let acl = acc.acl("cell");
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(acl["rules"][1]["key_exprs"][0], "arm/cell/params");
        assert_eq!(acl["subjects"][0]["usernames"], json!(["op", "viewer"]));
        assert_eq!(acl["subjects"][1]["usernames"], json!(["op"]));
        let telemetry = acl["rules"][0]["key_exprs"].as_array().unwrap();
        assert!(telemetry.iter().all(|k| k != "arm/cell/params"));
        // zenoh itself parses the whole configuration.
        crate::listener_config(&["tcp/127.0.0.1:0".into()], Some(&acc), "cell").unwrap();
    }

    #[test]
    fn hostile_or_wrong_files_are_refused_with_the_reason() {
        let (_d, a) = files("viewer:v1\nop:o1\n", 0o644, ACCESS);
        let e = Access::load(&a).unwrap_err().to_string();
        assert!(e.contains("readable by others"), "{e}");
        let (_d, a) = files("viewer:v1\n", 0o600, ACCESS);
        let e = Access::load(&a).unwrap_err().to_string();
        assert!(e.contains("\"op\" is not in"), "{e}");
        let (_d, a) = files("viewer\n", 0o600, ACCESS);
        let e = Access::load(&a).unwrap_err().to_string();
        assert!(e.contains("not `user:password`"), "{e}");
        let (_d, a) = files("viewer:v\n", 0o600, "users_file = \"users.txt\"\n");
        let e = Access::load(&a).unwrap_err().to_string();
        assert!(e.contains("nobody"), "{e}");
        let (_d, a) = files(
            "viewer:v\n",
            0o600,
            "users_file = \"users.txt\"\nadmin = [\"x\"]\n",
        );
        assert!(matches!(Access::load(&a), Err(AccessError::Parse { .. })));
    }
}
