//! Finding the Python virtual environment and the `affectrl_face` package.
//!
//! The venv, in this order:
//! 1. `LiveOptions::venv` if given;
//! 2. `$AFFECTRL_VENV` if set (as `scripts/setup-python.sh` uses it);
//! 3. a `.venv` in the directory of the running executable or any directory above it
//!    (`target/debug/affect-proc` finds `<repo>/.venv`);
//! 4. `<repo>/.venv` of the source tree this crate was built from (CARGO_MANIFEST_DIR
//!    at build time).
//!
//! A path given by 1 or 2 that is not a venv is an error (no silent fallback). A venv is
//! a directory with `pyvenv.cfg` and `bin/python`.
//!
//! The `affectrl_face` package directory (`affect-proc/python`, put first on
//! `sys.path`): `$AFFECTRL_FACE_DIR` if set, else `affect-proc/python` in the directory
//! of the executable or any above it, else the one of the source tree it was built from.

use std::path::{Path, PathBuf};

/// The command that makes the venv, for messages.
pub const SETUP_HINT: &str = "run `bash scripts/setup-python.sh` in the affectrl repository";

const MANIFEST_DIR: &str = env!("CARGO_MANIFEST_DIR");

/// A found virtual environment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Venv {
    pub dir: PathBuf,
    /// `<dir>/bin/python`.
    pub python: PathBuf,
    /// `version` (or `version_info`) of pyvenv.cfg, e.g. "3.11.7".
    pub version: Option<String>,
    /// Where it was found ("AFFECTRL_VENV", "next to the executable", ...).
    pub found_by: &'static str,
}

impl Venv {
    /// "3.11" of `version`.
    pub fn major_minor(&self) -> Option<String> {
        let v = self.version.as_deref()?;
        let mut parts = v.split('.');
        Some(format!("{}.{}", parts.next()?, parts.next()?))
    }
}

fn is_venv(dir: &Path) -> bool {
    dir.join("pyvenv.cfg").is_file() && dir.join("bin").join("python").exists()
}

fn read_version(dir: &Path) -> Option<String> {
    let cfg = std::fs::read_to_string(dir.join("pyvenv.cfg")).ok()?;
    cfg.lines().find_map(|line| {
        let (k, v) = line.split_once('=')?;
        matches!(k.trim(), "version" | "version_info").then(|| v.trim().to_string())
    })
}

fn venv_at(dir: &Path, found_by: &'static str) -> Venv {
    Venv {
        dir: dir.to_path_buf(),
        python: dir.join("bin").join("python"),
        version: read_version(dir),
        found_by,
    }
}

/// The directories holding the executable and above it.
fn exe_ancestors() -> Vec<PathBuf> {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .map(|p| p.ancestors().map(Path::to_path_buf).collect())
        .unwrap_or_default()
}

fn repo_dir() -> PathBuf {
    Path::new(MANIFEST_DIR)
        .parent()
        .unwrap_or(Path::new(MANIFEST_DIR))
        .to_path_buf()
}

/// Find the venv (see the module docs); the error is one line saying where it looked
/// and what to run.
pub fn find_venv(explicit: Option<&Path>) -> Result<Venv, String> {
    let bad = |dir: &Path, origin: &str| {
        format!(
            "Python venv {} ({origin}) {}; {SETUP_HINT} (set AFFECTRL_VENV to choose where)",
            dir.display(),
            if dir.exists() {
                "is not a virtual environment (no pyvenv.cfg or bin/python)"
            } else {
                "does not exist"
            }
        )
    };
    if let Some(dir) = explicit {
        return if is_venv(dir) {
            Ok(venv_at(dir, "given"))
        } else {
            Err(bad(dir, "given"))
        };
    }
    if let Some(dir) = std::env::var_os("AFFECTRL_VENV").filter(|v| !v.is_empty()) {
        let dir = PathBuf::from(dir);
        return if is_venv(&dir) {
            Ok(venv_at(&dir, "AFFECTRL_VENV"))
        } else {
            Err(bad(&dir, "from AFFECTRL_VENV"))
        };
    }
    for dir in exe_ancestors() {
        let v = dir.join(".venv");
        if is_venv(&v) {
            return Ok(venv_at(&v, "above the executable"));
        }
    }
    let built = repo_dir().join(".venv");
    if is_venv(&built) {
        return Ok(venv_at(&built, "in the source tree"));
    }
    Err(format!(
        "no Python venv for the live affect sources (AFFECTRL_VENV is unset, no .venv \
         above the executable, none at {}); {SETUP_HINT}",
        built.display()
    ))
}

/// The directory holding the `affectrl_face` package, if found.
pub fn find_package_dir() -> Option<PathBuf> {
    if let Some(dir) = std::env::var_os("AFFECTRL_FACE_DIR").filter(|v| !v.is_empty()) {
        return Some(PathBuf::from(dir));
    }
    let has_package = |d: &Path| d.join("affectrl_face").join("__init__.py").is_file();
    exe_ancestors()
        .into_iter()
        .map(|d| d.join("affect-proc").join("python"))
        .chain(std::iter::once(Path::new(MANIFEST_DIR).join("python")))
        .find(|d| has_package(d))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_explicit_path_that_is_not_a_venv_is_a_clear_error() {
        let e = find_venv(Some(Path::new("/nonexistent/venv"))).unwrap_err();
        assert!(
            e.contains("/nonexistent/venv (given) does not exist"),
            "{e}"
        );
        assert!(e.contains("scripts/setup-python.sh"), "{e}");
        let dir = std::env::temp_dir();
        let e = find_venv(Some(&dir)).unwrap_err();
        assert!(e.contains("is not a virtual environment"), "{e}");
    }

    #[test]
    fn a_venv_is_recognised_with_its_version() {
        let dir = std::env::temp_dir().join(format!("affect-proc-venv-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("bin")).unwrap();
        std::fs::write(dir.join("bin/python"), "").unwrap();
        std::fs::write(dir.join("pyvenv.cfg"), "home = /x\nversion = 3.11.7\n").unwrap();
        let v = find_venv(Some(&dir)).unwrap();
        assert_eq!(v.python, dir.join("bin/python"));
        assert_eq!(v.major_minor().as_deref(), Some("3.11"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_package_dir_of_the_source_tree_is_found() {
        let d = find_package_dir().unwrap();
        assert!(d.join("affectrl_face/__init__.py").is_file());
    }
}
