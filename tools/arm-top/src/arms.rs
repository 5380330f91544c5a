//! Which arms to watch: the domains given with `--domain`, or a launch's `arms.json`
//! (`--launch DIR`), which names each arm and its domain. The file is the launcher's; fields
//! this monitor does not use (and fields added later) are ignored.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;

/// The name of a launch's list of arms, in the launch's folder.
pub const ARMS_FILE: &str = "arms.json";

/// One watched arm.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Arm {
    /// What the screen calls it (the domain when nothing names it).
    pub name: String,
    /// Its iceoryx2 domain.
    pub domain: String,
}

/// `arms.json`: `{"arms": [{"name", "domain", "config", "out"}, ...]}`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default)]
pub struct ArmsFile {
    /// The launch's arms, in launch order.
    pub arms: Vec<ArmEntry>,
}

/// One arm of `arms.json`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default)]
pub struct ArmEntry {
    /// The arm's name.
    pub name: String,
    /// Its iceoryx2 domain.
    pub domain: String,
    /// Its scenario file.
    pub config: Option<PathBuf>,
    /// Its output folder.
    pub out: Option<PathBuf>,
}

/// The arms of `--domain` (each already a valid domain name).
pub fn from_domains(domains: &[String]) -> Result<Vec<Arm>> {
    let arms: Vec<Arm> = domains
        .iter()
        .map(|d| Arm {
            name: d.clone(),
            domain: d.clone(),
        })
        .collect();
    check_distinct(&arms, "--domain")?;
    Ok(arms)
}

/// The arms of the launch in `dir` (its `arms.json`).
pub fn from_launch(dir: &Path) -> Result<Vec<Arm>> {
    let path = dir.join(ARMS_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading the launch's arms from {}", path.display()))?;
    parse(&text).with_context(|| format!("the launch's arms list {} is malformed", path.display()))
}

/// The arms `text` (an `arms.json`) lists.
pub fn parse(text: &str) -> Result<Vec<Arm>> {
    let file: ArmsFile = serde_json::from_str(text).context("not a valid arms list")?;
    if file.arms.is_empty() {
        bail!("no arms listed (expected {{\"arms\": [{{\"name\": …, \"domain\": …}}, …]}})");
    }
    let arms = file
        .arms
        .into_iter()
        .enumerate()
        .map(|(i, e)| {
            let domain = arm_ipc::parse_domain(&e.domain)
                .map_err(|why| anyhow::anyhow!("arm {i} ({:?}): domain: {why}", e.name))?;
            let name = if e.name.is_empty() {
                domain.clone()
            } else {
                e.name
            };
            Ok(Arm { name, domain })
        })
        .collect::<Result<Vec<_>>>()?;
    check_distinct(&arms, "the arms list")?;
    Ok(arms)
}

/// One panel per domain: a domain given twice would be watched twice.
fn check_distinct(arms: &[Arm], source: &str) -> Result<()> {
    for (i, a) in arms.iter().enumerate() {
        if arms[..i].iter().any(|b| b.domain == a.domain) {
            bail!("{source} names domain `{}` twice", a.domain);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("arm-top-arms-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_launch_file_names_each_arm_and_its_domain() {
        let d = dir("good");
        let text = r#"{"arms": [
            {"name": "left", "domain": "arm0", "config": "/s.toml", "out": "/out/arm0"},
            {"name": "right", "domain": "arm1", "config": "/s.toml", "out": "/out/arm1"}
        ]}"#;
        std::fs::write(d.join(ARMS_FILE), text).unwrap();
        let arms = from_launch(&d).unwrap();
        let want = |n: &str, d: &str| Arm {
            name: n.into(),
            domain: d.into(),
        };
        assert_eq!(arms, [want("left", "arm0"), want("right", "arm1")]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn unknown_and_missing_optional_fields_are_tolerated() {
        let text = r#"{"version": 2, "arms": [
            {"name": "a", "domain": "d0", "pins": [0, 1], "extra": {"x": 1}},
            {"domain": "d1"}
        ], "started": "now"}"#;
        let arms = parse(text).unwrap();
        assert_eq!(arms[0].name, "a");
        // Unnamed: called by its domain.
        assert_eq!(
            (arms[1].name.as_str(), arms[1].domain.as_str()),
            ("d1", "d1")
        );
    }

    #[test]
    fn a_missing_file_is_an_error_naming_it() {
        let d = dir("missing");
        let e = format!("{:#}", from_launch(&d).unwrap_err());
        assert!(e.contains(&d.join(ARMS_FILE).display().to_string()), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_malformed_file_is_an_error_naming_it() {
        let d = dir("bad");
        let path = d.join(ARMS_FILE).display().to_string();
        for bad in [
            "{\"arms\": [",
            "[1, 2]",
            "{\"arms\": []}",
            "{\"arms\": [{\"name\": \"x\"}]}",
            "{\"arms\": [{\"domain\": \"a b\"}]}",
            "{\"arms\": [{\"domain\": \"a\"}, {\"domain\": \"a\"}]}",
        ] {
            std::fs::write(d.join(ARMS_FILE), bad).unwrap();
            let e = format!("{:#}", from_launch(&d).unwrap_err());
            assert!(e.contains(&path), "{bad}: {e}");
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn domains_given_twice_are_refused() {
        let two = ["a".to_owned(), "b".to_owned()];
        assert_eq!(from_domains(&two).unwrap().len(), 2);
        assert!(from_domains(&["a".to_owned(), "a".to_owned()]).is_err());
    }
}
