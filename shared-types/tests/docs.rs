//! The documentation against the tree: the driver contract states the contract version the
//! code has, every relative link of README.md and docs/ names a path inside the repository,
//! and the README stays a front page.

use std::fs;
use std::path::{Component, Path, PathBuf};

/// The README's length limit (issue 27: a front page, not a manual).
const README_MAX_LINES: usize = 250;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("shared-types sits in the workspace root")
        .to_path_buf()
}

fn read(path: &Path) -> String {
    fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

/// Every `*.md` file under `dir`, recursively, sorted.
fn markdown_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in fs::read_dir(&d).unwrap_or_else(|e| panic!("listing {}: {e}", d.display())) {
            let path = entry.expect("directory entry").path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "md") {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

/// The numbers `N` that follow `prefix` in `text` (`prefix` then ASCII digits).
fn numbers_after(text: &str, prefix: &str) -> Vec<u64> {
    let lower = text.to_lowercase();
    lower
        .match_indices(prefix)
        .filter_map(|(i, _)| {
            let digits: String = lower[i + prefix.len()..]
                .chars()
                .take_while(char::is_ascii_digit)
                .collect();
            digits.parse().ok()
        })
        .collect()
}

/// The contract versions `docs/driver-contract.md` states: its title's "(contract version N)"
/// and every other "contract version N" or "`contract_version` (= N)" in it.
fn stated_contract_versions(text: &str) -> Vec<u64> {
    let mut v = numbers_after(text, "contract version ");
    v.extend(numbers_after(text, "`contract_version` (= "));
    v
}

#[test]
fn driver_contract_states_the_code_s_contract_version() {
    let path = repo_root().join("docs/driver-contract.md");
    let text = read(&path);
    let title = text.lines().next().unwrap_or_default();
    let in_title = numbers_after(title, "contract version ");
    assert_eq!(
        in_title,
        vec![u64::from(shared_types::CONTRACT_VERSION)],
        "the title of {} must say \"(contract version {})\": {title:?}",
        path.display(),
        shared_types::CONTRACT_VERSION
    );
    let wrong: Vec<u64> = stated_contract_versions(&text)
        .into_iter()
        .filter(|&v| v != u64::from(shared_types::CONTRACT_VERSION))
        .collect();
    assert!(
        wrong.is_empty(),
        "{} states contract version(s) {wrong:?}; the code has {}",
        path.display(),
        shared_types::CONTRACT_VERSION
    );
}

/// The link targets of one Markdown text: inline links and images `[..](target)` and
/// reference definitions `[label]: target`, outside fenced code blocks and code spans; and
/// code spans that start with `../`, which name a path relative to the page as a link does.
fn link_targets(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut fenced = false;
    // A code span may continue on the next line of its paragraph.
    let mut in_code = false;
    for line in text.lines() {
        let trimmed = line.trim_start();
        if trimmed.is_empty() {
            in_code = false;
        }
        if trimmed.starts_with("```") || trimmed.starts_with("~~~") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        // Code spans hold example syntax, not links.
        let mut plain = String::with_capacity(line.len());
        let mut code = String::new();
        for c in line.chars() {
            if c == '`' {
                if in_code && code.starts_with("../") {
                    out.push(
                        code.split_whitespace()
                            .next()
                            .unwrap_or_default()
                            .to_string(),
                    );
                }
                code.clear();
                in_code = !in_code;
            } else if in_code {
                code.push(c);
            } else {
                plain.push(c);
            }
        }
        if let Some(rest) = plain.trim_start().strip_prefix('[') {
            if let Some((_, target)) = rest.split_once("]:") {
                if let Some(t) = target.split_whitespace().next() {
                    out.push(t.trim_matches(|c| c == '<' || c == '>').to_string());
                }
            }
        }
        let mut rest = plain.as_str();
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(end) = after.find(')') else { break };
            let target = after[..end].split_whitespace().next().unwrap_or_default();
            out.push(target.trim_matches(|c| c == '<' || c == '>').to_string());
            rest = &after[end..];
        }
    }
    out
}

/// Why `target`, linked from `file`, does not name a path inside `root` (None: it does, or
/// it is an external URL or a same-page anchor).
fn broken(root: &Path, file: &Path, target: &str) -> Option<String> {
    if target.starts_with("https://") || target.starts_with("http://") || target.starts_with('#') {
        return None;
    }
    if target.contains(':') {
        return Some("not a relative path or an http(s) URL".into());
    }
    let path = target.split('#').next().unwrap_or_default();
    if path.is_empty() {
        return Some("empty link".into());
    }
    if path.starts_with('/') {
        return Some("absolute path".into());
    }
    let mut resolved = file.parent().expect("a file has a folder").to_path_buf();
    for part in Path::new(path).components() {
        if part == Component::ParentDir {
            if !resolved.pop() {
                return Some("leaves the file system root".into());
            }
        } else if let Component::Normal(p) = part {
            resolved.push(p);
        }
    }
    if !resolved.starts_with(root) {
        return Some("leaves the repository".into());
    }
    if !resolved.exists() {
        return Some(format!("{} does not exist", resolved.display()));
    }
    None
}

#[test]
fn every_relative_link_names_a_path_inside_the_repository() {
    let root = repo_root();
    let mut files = vec![root.join("README.md")];
    files.extend(markdown_files(&root.join("docs")));
    let mut problems = Vec::new();
    let mut checked = 0;
    for file in &files {
        for target in link_targets(&read(file)) {
            checked += 1;
            if let Some(why) = broken(&root, file, &target) {
                let shown = file.strip_prefix(&root).unwrap_or(file);
                problems.push(format!("{}: ({target}): {why}", shown.display()));
            }
        }
    }
    assert!(checked > 0, "no links found: is the link parser broken?");
    assert!(
        problems.is_empty(),
        "broken links:\n{}",
        problems.join("\n")
    );
}

#[test]
fn readme_is_a_front_page() {
    let text = read(&repo_root().join("README.md"));
    let lines = text.lines().count();
    assert!(
        lines <= README_MAX_LINES,
        "README.md has {lines} lines; at most {README_MAX_LINES} (move the detail to docs/)"
    );
}

#[test]
fn the_link_parser_finds_links_and_skips_code() {
    let md = "see [a](docs/a.md#x) and ![fig](docs/f.png)\n`[no](code.md)` `../up.md` `a\n[no](span.md)`\n\n```\n[no](fenced.md)\n```\n[ref]: ../outside.md\n";
    assert_eq!(
        link_targets(md),
        ["docs/a.md#x", "docs/f.png", "../up.md", "../outside.md"]
    );
    let root = repo_root();
    let readme = root.join("README.md");
    assert_eq!(
        broken(&root, &readme, "docs/driver-contract.md#services"),
        None
    );
    assert!(broken(&root, &readme, "../shared/reference/x.md").is_some());
    assert!(broken(&root, &readme, "docs/no-such-page.md").is_some());
    assert!(broken(&root, &readme, "/etc/passwd").is_some());
    assert_eq!(broken(&root, &readme, "https://example.org/x"), None);
}
