//! Every dependency a workspace crate lists is used by that crate's code: a crate
//! listed and never named costs build time and supply-chain surface for nothing.
//!
//! A dependency counts as used when its Rust name (`-` as `_`) appears as a word in the
//! files that can use it: `src/` for `[dependencies]` (plus `build.rs`), `src/`,
//! `tests/`, `benches/` and `examples/` for `[dev-dependencies]`, `build.rs` for
//! `[build-dependencies]`. A dependency that is needed without being named (a feature
//! switch, a crate pulled in for a derive's expansion) is listed with its reason under
//! `[package.metadata.dependencies] unnamed = ["name"]` in its Cargo.toml.

use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Whether `word` occurs in `text` with no identifier character on either side.
fn names(text: &str, word: &str) -> bool {
    let ident = |c: char| c.is_alphanumeric() || c == '_';
    text.match_indices(word).any(|(i, _)| {
        let before = text[..i].chars().next_back();
        let after = text[i + word.len()..].chars().next();
        !before.is_some_and(ident) && !after.is_some_and(ident)
    })
}

/// The dependencies of one section of a crate's manifest that its files never name.
fn unnamed(crate_dir: &Path, manifest: &toml::Table, section: &str) -> Vec<String> {
    let Some(deps) = manifest.get(section).and_then(|d| d.as_table()) else {
        return Vec::new();
    };
    let folders: &[&str] = match section {
        "dependencies" => &["src"],
        "dev-dependencies" => &["src", "tests", "benches", "examples"],
        _ => &[],
    };
    let mut files = Vec::new();
    for folder in folders {
        rust_files(&crate_dir.join(folder), &mut files);
    }
    if section != "dev-dependencies" {
        files.push(crate_dir.join("build.rs"));
    }
    let text: String = files
        .iter()
        .filter_map(|f| std::fs::read_to_string(f).ok())
        .collect();
    let allowed: Vec<&str> = manifest
        .get("package")
        .and_then(|p| p.get("metadata"))
        .and_then(|m| m.get("dependencies"))
        .and_then(|d| d.get("unnamed"))
        .and_then(|u| u.as_array())
        .map(|a| a.iter().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    deps.keys()
        .filter(|name| !allowed.contains(&name.as_str()))
        .filter(|name| !names(&text, &name.replace('-', "_")))
        .cloned()
        .collect()
}

fn manifest(dir: &Path) -> toml::Table {
    let path = dir.join("Cargo.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn every_listed_dependency_is_named_by_the_crate_that_lists_it() {
    let root = Path::new(ROOT);
    let workspace = manifest(root);
    let members: Vec<String> = workspace["workspace"]["members"]
        .as_array()
        .expect("workspace.members")
        .iter()
        .filter_map(|m| m.as_str().map(str::to_string))
        .collect();
    assert!(members.len() >= 7, "members: {members:?}");
    let mut unused = Vec::new();
    for member in &members {
        let dir = root.join(member);
        let manifest = manifest(&dir);
        for section in ["dependencies", "dev-dependencies", "build-dependencies"] {
            for dep in unnamed(&dir, &manifest, section) {
                unused.push(format!(
                    "{} [{section}] {dep}",
                    dir.join("Cargo.toml")
                        .strip_prefix(root)
                        .unwrap_or(&dir)
                        .display()
                ));
            }
        }
    }
    assert!(
        unused.is_empty(),
        "listed and never named (remove them, or list them with a reason under \
         [package.metadata.dependencies] unnamed):\n{}",
        unused.join("\n")
    );
}

#[test]
fn a_dependency_is_found_only_as_a_whole_word() {
    assert!(names("use serde::Serialize;", "serde"));
    assert!(names("x: serde_json::Value", "serde_json"));
    assert!(!names("x: serde_json::Value", "serde"));
    assert!(!names("my_csv_reader()", "csv"));
    assert!(names("#[derive(thiserror::Error)]", "thiserror"));
}
