//! Helpers of the live tests: the venv (a missing one FAILS the tests with what to
//! run, never skips them), the real test images shipped inside the installed PyPI
//! packages (found by `affectrl_face.testdata`, never copied into the repository), and
//! scratch directories.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("fixtures")
}

/// The venv the live sources will use; panics (fails the test) if there is none.
pub fn venv() -> PathBuf {
    match affect_proc::live::find_venv(None) {
        Ok(v) => v.dir,
        Err(e) => panic!(
            "the live tests need the Python venv: {e}\n(run `bash scripts/setup-python.sh` \
             in {} and rerun)",
            repo().display()
        ),
    }
}

/// Path of a real test file (`affectrl_face.testdata.path(name)`), asked of the venv's
/// python so the answer does not depend on the embedded interpreter under test.
pub fn testdata(name: &str) -> PathBuf {
    let python = venv().join("bin").join("python");
    let out = Command::new(&python)
        .arg("-c")
        .arg("import sys; from affectrl_face import testdata; print(testdata.path(sys.argv[1]))")
        .arg(name)
        .env("PYTHONPATH", repo().join("affect-proc").join("python"))
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python.display()));
    assert!(
        out.status.success(),
        "test file {name} not found: {} (run `bash scripts/setup-python.sh`)",
        String::from_utf8_lossy(&out.stderr).trim()
    );
    PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
}

/// A fresh scratch directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir()
        .join(format!("affect-proc-test-{}", std::process::id()))
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A folder holding symlinks to the named test images (numbered to keep their order).
pub fn image_dir(name: &str, images: &[&str]) -> PathBuf {
    let dir = scratch(name);
    for (i, image) in images.iter().enumerate() {
        let target = testdata(image);
        let ext = target.extension().unwrap().to_string_lossy().into_owned();
        std::os::unix::fs::symlink(&target, dir.join(format!("{i:02}.{ext}"))).unwrap();
    }
    dir
}

/// A face set built by `affect-proc/python/make_face_set.py` (from the packages' real
/// images) in a fresh scratch folder.
pub fn face_set(name: &str, difficulty: f64, per_class: u32, seed: u32) -> PathBuf {
    let dir = scratch(name);
    let python = venv().join("bin").join("python");
    let out = Command::new(&python)
        .arg(repo().join("affect-proc/python/make_face_set.py"))
        .arg(&dir)
        .args(["--difficulty", &difficulty.to_string()])
        .args(["--per-class", &per_class.to_string()])
        .args(["--seed", &seed.to_string()])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python.display()));
    assert!(
        out.status.success(),
        "make_face_set.py failed: {}",
        String::from_utf8_lossy(&out.stderr).trim()
    );
    dir
}
