//! With the `python` feature: make the binaries, tests, examples and benches of this
//! package load the libpython they were linked against (an rpath to PyO3's `lib_dir`),
//! not whichever `libpython3.X.so` the dynamic loader finds first (on Debian the
//! system one in /lib), and pass the build-time Python facts to the crate so it can
//! check at run time that the venv and the loaded library match.
//!
//! PyO3 picks the interpreter from `PYO3_PYTHON` (else `python3` on PATH); build with
//! `PYO3_PYTHON=<repo>/.venv/bin/python` (or the `python3` the venv was made from).
//!
//! The rpath is a link argument of this package's own targets only. A package whose
//! binaries link affect-proc with the `python` feature (the root `affectrl`) gets the
//! directory as `DEP_AFFECT_PROC_PYTHON_LIB_DIR` in its build script (the `links`
//! metadata of this package; empty without the feature) and should add the same rpath:
//!
//! ```text
//! if let Ok(dir) = std::env::var("DEP_AFFECT_PROC_PYTHON_LIB_DIR") {
//!     if !dir.is_empty() { println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}"); }
//! }
//! ```

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    #[cfg(feature = "python")]
    python();
    #[cfg(not(feature = "python"))]
    println!("cargo:lib_dir=");
}

#[cfg(feature = "python")]
fn python() {
    let config = pyo3_build_config::get();
    let version = format!("{}.{}", config.version().major, config.version().minor);
    println!("cargo:rustc-env=AFFECT_PROC_PYTHON_VERSION={version}");
    let lib_dir = config.lib_dir().unwrap_or_default();
    println!("cargo:rustc-env=AFFECT_PROC_PYTHON_LIB_DIR={lib_dir}");
    // Metadata for the build scripts of dependents (DEP_AFFECT_PROC_PYTHON_LIB_DIR).
    println!(
        "cargo:lib_dir={}",
        if config.shared() { lib_dir } else { "" }
    );
    let executable = config.executable().unwrap_or_default();
    println!("cargo:rustc-env=AFFECT_PROC_PYTHON_EXECUTABLE={executable}");
    if !config.shared() {
        println!(
            "cargo:warning=affect-proc: PyO3 links a static libpython {version} \
             (from {executable}); no rpath needed"
        );
        return;
    }
    if lib_dir.is_empty() {
        println!(
            "cargo:warning=affect-proc: PyO3 reports no lib_dir for {executable}; the \
             binaries will load whichever libpython{version} the loader finds"
        );
        return;
    }
    println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
}
