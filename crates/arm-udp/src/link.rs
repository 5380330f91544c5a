//! The `[driver.udp]` section of a scenario file, as the bridge and the emulator read it: the
//! shared key (from `key_file`, checked) and the sequence window. One file configures both
//! sides of a link; the emulator's `--key-file` may override the key for tests.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use arm_schema::config::{DriverSections, UdpLinkConfig};
use serde::Deserialize;

use crate::protocol::Key;

/// What a side of the link uses.
#[derive(Debug, Clone)]
pub struct Link {
    /// The key, if one is configured.
    pub key: Option<Key>,
    /// The key file it came from (for logs).
    pub key_file: Option<PathBuf>,
    /// How far ahead (bridge) or behind (robot) a seq may be.
    pub seq_window: u64,
}

/// The scenario's sections this reads; serde ignores the others.
#[derive(Deserialize)]
struct File {
    #[serde(default)]
    driver: DriverSections,
}

/// Reads `[driver.udp]` of `config` (none: the defaults, no key). A relative `key_file` is
/// taken from the scenario file's folder; `key_file_override` replaces the file's.
pub fn load(config: Option<&Path>, key_file_override: Option<&Path>) -> Result<Link> {
    let udp = match config {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read config {}", p.display()))?;
            let f: File = toml::from_str(&text)
                .with_context(|| format!("invalid [driver] section in {}", p.display()))?;
            f.driver.udp.unwrap_or_default()
        }
        None => UdpLinkConfig::default(),
    };
    udp.validate()?;
    let base = config.and_then(Path::parent).unwrap_or(Path::new("."));
    let key_file = match key_file_override {
        Some(k) => Some(k.to_owned()),
        None => udp.key_file.as_ref().map(|k| base.join(k)),
    };
    let key = match &key_file {
        Some(k) => Some(
            Key::from_file(k).with_context(|| format!("[driver.udp] key_file {}", k.display()))?,
        ),
        None => None,
    };
    Ok(Link {
        key,
        key_file,
        seq_window: udp.seq_window,
    })
}
