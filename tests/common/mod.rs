//! Helpers shared by the integration tests that start real processes.
// Each test file uses only some of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The repository root (the root package's manifest directory).
pub const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The `affectrl` binary under test.
pub fn affectrl() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_affectrl"))
}

/// The venv's interpreter, if the venv exists.
pub fn venv_python_if_any() -> Option<PathBuf> {
    let py = Path::new(ROOT).join(".venv/bin/python");
    py.exists().then_some(py)
}

/// Build the child binaries (world-proc, agent-proc, affect-proc) once, with the
/// profile of `affectrl`; affect-proc embeds the venv's Python when PYO3_PYTHON is not
/// set and the venv exists, as `scripts/test.sh` builds it.
pub fn ensure_children() {
    static BUILT: OnceLock<()> = OnceLock::new();
    BUILT.get_or_init(|| {
        let release = affectrl().components().any(|c| c.as_os_str() == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(ROOT).args([
            "build",
            "-p",
            "world-proc",
            "-p",
            "agent-proc",
            "-p",
            "affect-proc",
            "--bins",
        ]);
        if std::env::var_os("PYO3_PYTHON").is_none() {
            if let Some(py) = venv_python_if_any() {
                cmd.env("PYO3_PYTHON", py);
            }
        }
        if release {
            cmd.arg("--release");
        } else {
            cmd.args(["--profile", "test"]);
        }
        let status = cmd
            .status()
            .expect("running cargo build for the child binaries");
        assert!(status.success(), "building the child binaries failed");
    });
}
