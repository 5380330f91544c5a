//! The arm control stack beyond one machine, on zenoh: how `arm-bridge` listens
//! ([`listener_config`], with [`access::Access`] turning a users file and two lists of names
//! into zenoh's user/password authentication and an access-control list), how remote tools
//! connect ([`client::Remote`]), the remote parameter client ([`client::RemoteParams`]) and
//! the count of what zenoh refused ([`refusals`]). The keys and JSON shapes are the contract
//! in `shared_types::remote`.
//!
//! The loop never touches any of this: the bridge is an onlooker on the helper core, and a
//! remote change goes through the same `arm/params` service, validation and stamping as a
//! local `arm-param`.

pub mod access;
pub mod client;
pub mod refusals;

use serde_json::json;

pub use access::{Access, AccessError};
pub use client::{Remote, RemoteError, RemoteParams};

/// The bridge's default zenoh endpoint: loopback only (listening beyond it is opt-in).
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// Is `endpoint` (`tcp/HOST:PORT`) reachable from this machine only?
pub fn is_loopback(endpoint: &str) -> bool {
    let addr = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let addr = addr.split('#').next().unwrap_or(addr);
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// The bridge's zenoh configuration: a peer listening on `listen`, with no multicast or gossip
/// scouting (nothing announced on the network; remote tools connect to the endpoint), and,
/// with `access`, user/password authentication and its access-control list for `domain`.
pub fn listener_config(
    listen: &[String],
    access: Option<&Access>,
    domain: &str,
) -> Result<zenoh::Config, RemoteError> {
    let mut cfg = json!({
        "mode": "peer",
        "listen": { "endpoints": listen },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
    });
    if let Some(a) = access {
        cfg["transport"] = json!({ "auth": { "usrpwd": {
            "dictionary_file": a.users_file.display().to_string(),
        } } });
        cfg["access_control"] = a.acl(domain);
    }
    zenoh::Config::from_json5(&cfg.to_string()).map_err(|e| RemoteError::Config(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_endpoints_are_told_apart() {
        for e in [
            "tcp/127.0.0.1:7447",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
            "tcp/127.0.0.2:1",
        ] {
            assert!(is_loopback(e), "{e}");
        }
        for e in ["tcp/0.0.0.0:7447", "tcp/10.0.0.1:7447", "tcp/[::]:7447"] {
            assert!(!is_loopback(e), "{e}");
        }
    }

    #[test]
    fn the_default_listener_is_a_valid_config() {
        assert!(listener_config(&[DEFAULT_LISTEN.into()], None, "arm").is_ok());
    }
}
