//! The process-wide Python thread and the interpreter it starts through `PyConfig`, with
//! the facts of that interpreter ([`PythonInfo`]) and `sys.path`.
//!
//! Interpreter start: `PyConfig_InitPythonConfig`, then `executable = <venv>/bin/python`
//! (so Python's own path computation finds the venv through its `pyvenv.cfg`: `sys.prefix`
//! is the venv and its site-packages is on `sys.path`, with the standard library of the
//! venv's base Python), `use_environment = 0` (PYTHONHOME, which breaks an embedded
//! interpreter, and every other PYTHON* variable are ignored; `$PYTHONPATH` is added to
//! `sys.path` by hand), no user site-packages, no signal handlers. If `sys.prefix` is not
//! the venv after all, its site-packages is added with `site.addsitedir` and a warning
//! is recorded in `PythonInfo::warnings`.

use crate::live::env::{find_package_dir, find_venv, Venv, SETUP_HINT};
use crate::live::{LiveError, PythonInfo};
use pyo3::ffi;
use pyo3::prelude::*;
use pyo3::types::PyList;
use std::ffi::{CStr, CString};
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};
use std::sync::{mpsc, Mutex};
use std::time::Instant;

/// Python version PyO3 built against ("3.11").
const BUILD_PYTHON_VERSION: &str = env!("AFFECT_PROC_PYTHON_VERSION");
/// Directory of the libpython PyO3 linked (the rpath).
const BUILD_PYTHON_LIB_DIR: &str = env!("AFFECT_PROC_PYTHON_LIB_DIR");
/// The interpreter PyO3 asked at build time (PYO3_PYTHON or python3).
const BUILD_PYTHON_EXECUTABLE: &str = env!("AFFECT_PROC_PYTHON_EXECUTABLE");

pub(super) type Job = Box<dyn for<'py> FnOnce(Python<'py>) + Send>;

/// The running Python thread.
struct PyThread {
    jobs: mpsc::Sender<Job>,
    venv: Venv,
    info: PythonInfo,
}

/// The Python thread, once started (or why it could not start: permanent for the
/// process, as an interpreter cannot be started twice).
static PY: Mutex<Option<Result<PyThread, LiveError>>> = Mutex::new(None);

/// Description of the live source (or check) currently using the Python thread.
static BUSY: Mutex<Option<String>> = Mutex::new(None);

/// Mark the Python thread as used by `what` (a live source, a check, a file set) until
/// [`release`]; an error if something else uses it.
pub(super) fn claim(what: &str) -> Result<(), LiveError> {
    let mut busy = BUSY.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(running) = busy.as_ref() {
        return Err(LiveError::Busy {
            running: running.clone(),
        });
    }
    *busy = Some(what.to_string());
    Ok(())
}

/// The Python thread is free again.
pub(super) fn release() {
    *BUSY.lock().unwrap_or_else(|p| p.into_inner()) = None;
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

/// The Python thread for `venv` (started, with the interpreter, on first use). Returns
/// its job queue, the interpreter facts, and the interpreter start time if this call
/// started it.
pub(super) fn python_thread(
    explicit: Option<&Path>,
) -> Result<(mpsc::Sender<Job>, PythonInfo, f64), LiveError> {
    let venv = find_venv(explicit).map_err(LiveError::Venv)?;
    let mut py = PY.lock().unwrap_or_else(|p| p.into_inner());
    match py.as_ref() {
        Some(Ok(t)) if same_dir(&t.venv.dir, &venv.dir) => {
            return Ok((t.jobs.clone(), t.info.clone(), 0.0))
        }
        Some(Ok(t)) => {
            return Err(LiveError::Venv(format!(
                "the embedded Python already runs venv {}; one process cannot switch to {}",
                t.venv.dir.display(),
                venv.dir.display()
            )))
        }
        Some(Err(e)) => return Err(e.clone()),
        None => {}
    }
    if let Some(v) = venv.major_minor() {
        if v != BUILD_PYTHON_VERSION {
            return Err(LiveError::Venv(format!(
                "venv {} is Python {v} but this affect-proc was built against libpython \
                 {BUILD_PYTHON_VERSION} (of {BUILD_PYTHON_EXECUTABLE}); rebuild with \
                 PYO3_PYTHON={} or recreate the venv with Python {BUILD_PYTHON_VERSION} \
                 (AFFECTRL_PYTHON=python{BUILD_PYTHON_VERSION} bash scripts/setup-python.sh)",
                venv.dir.display(),
                venv.python.display()
            )));
        }
    }
    let (jobs, queue) = mpsc::channel::<Job>();
    let (init_tx, init_rx) = mpsc::sync_channel::<Result<PythonInfo, LiveError>>(1);
    let thread_venv = venv.clone();
    let spawned = std::thread::Builder::new()
        .name("affectrl-python".into())
        .spawn(move || {
            let init = start_interpreter(&thread_venv);
            let ok = init.is_ok();
            let _ = init_tx.send(init);
            if !ok {
                return;
            }
            for job in queue {
                let run = std::panic::AssertUnwindSafe(|| Python::attach(job));
                if std::panic::catch_unwind(run).is_err() {
                    release();
                }
            }
        });
    let result = match spawned {
        Err(e) => Err(LiveError::Interpreter(format!(
            "cannot start the Python thread: {e}"
        ))),
        Ok(_) => init_rx.recv().unwrap_or_else(|_| {
            Err(LiveError::Interpreter(
                "the Python thread ended during interpreter start".into(),
            ))
        }),
    };
    match result {
        Ok(info) => {
            let ms = info.interpreter_ms;
            *py = Some(Ok(PyThread {
                jobs: jobs.clone(),
                venv,
                info: info.clone(),
            }));
            Ok((jobs, info, ms))
        }
        Err(e) => {
            *py = Some(Err(e.clone()));
            Err(e)
        }
    }
}

fn status_message(status: &ffi::PyStatus) -> String {
    let text = |p: *const std::ffi::c_char| {
        if p.is_null() {
            None
        } else {
            // SAFETY: PyStatus strings are static NUL-terminated C strings.
            Some(unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
        }
    };
    match (text(status.func), text(status.err_msg)) {
        (Some(f), Some(m)) => format!("{f}: {m}"),
        (None, Some(m)) => m,
        (Some(f), None) => format!("{f} failed (exit code {})", status.exitcode),
        (None, None) => format!("failed (exit code {})", status.exitcode),
    }
}

/// Start the interpreter for `venv` on this thread (it becomes Python's main thread)
/// and release the GIL.
fn start_interpreter(venv: &Venv) -> Result<PythonInfo, LiveError> {
    let fail = |m: String| {
        LiveError::Interpreter(format!(
            "cannot start Python for venv {}: {m}; {SETUP_HINT}",
            venv.dir.display()
        ))
    };
    let exe = CString::new(venv.python.as_os_str().as_bytes())
        .map_err(|_| fail("the venv path contains a NUL byte".into()))?;
    let started = Instant::now();
    // SAFETY: the PyConfig is initialised by PyConfig_InitPythonConfig before any field
    // is touched, cleared exactly once, and Python is initialised at most once per
    // process (this runs once, on the Python thread, under the PY lock of the caller).
    unsafe {
        if ffi::Py_IsInitialized() != 0 {
            return Err(fail(
                "an interpreter was already started in this process by other code".into(),
            ));
        }
        let mut config = std::mem::MaybeUninit::<ffi::PyConfig>::uninit();
        ffi::PyConfig_InitPythonConfig(config.as_mut_ptr());
        let c = config.as_mut_ptr();
        (*c).use_environment = 0;
        (*c).user_site_directory = 0;
        (*c).install_signal_handlers = 0;
        (*c).parse_argv = 0;
        let status = ffi::PyConfig_SetBytesString(c, &raw mut (*c).executable, exe.as_ptr());
        if ffi::PyStatus_Exception(status) != 0 {
            ffi::PyConfig_Clear(c);
            return Err(fail(status_message(&status)));
        }
        let status = ffi::Py_InitializeFromConfig(c);
        ffi::PyConfig_Clear(c);
        if ffi::PyStatus_Exception(status) != 0 {
            return Err(fail(status_message(&status)));
        }
    }
    let interpreter_ms = started.elapsed().as_secs_f64() * 1e3;
    // SAFETY: the interpreter is initialised and this thread holds the GIL.
    let libpython = unsafe { loaded_library(ffi::Py_GetVersion as *const std::ffi::c_void) };
    let info = {
        // SAFETY: this thread holds the GIL (from initialisation) until PyEval_SaveThread
        // below; `assume_attached` gives the token for that span only.
        let py = unsafe { Python::assume_attached() };
        interpreter_facts(py, venv, interpreter_ms, libpython)
    };
    // SAFETY: release the GIL this thread got from initialisation; `Python::attach`
    // takes it again for each job.
    unsafe {
        ffi::PyEval_SaveThread();
    }
    info.map_err(fail)
}

/// The file a symbol was loaded from.
///
/// # Safety
/// `addr` must be the address of a function of a loaded shared object.
unsafe fn loaded_library(addr: *const std::ffi::c_void) -> String {
    let mut info: libc::Dl_info = unsafe { std::mem::zeroed() };
    // SAFETY: dladdr only reads the address and fills `info`.
    if unsafe { libc::dladdr(addr, &mut info) } == 0 || info.dli_fname.is_null() {
        return String::new();
    }
    // SAFETY: dli_fname is a NUL-terminated path owned by the loader.
    unsafe { CStr::from_ptr(info.dli_fname) }
        .to_string_lossy()
        .into_owned()
}

fn interpreter_facts(
    py: Python<'_>,
    venv: &Venv,
    interpreter_ms: f64,
    libpython: String,
) -> Result<PythonInfo, String> {
    let err = |e: PyErr| e.to_string();
    let sys = py.import("sys").map_err(err)?;
    let version: String = sys
        .getattr("version")
        .and_then(|v| v.extract())
        .map_err(err)?;
    let (major, minor): (u32, u32) = sys
        .getattr("version_info")
        .and_then(|v| Ok((v.get_item(0)?.extract()?, v.get_item(1)?.extract()?)))
        .map_err(err)?;
    let prefix: String = sys
        .getattr("prefix")
        .and_then(|v| v.extract())
        .map_err(err)?;
    let mut warnings = Vec::new();
    if format!("{major}.{minor}") != BUILD_PYTHON_VERSION {
        return Err(format!(
            "the loaded libpython ({libpython}) is Python {major}.{minor}, not the \
             {BUILD_PYTHON_VERSION} this affect-proc was built against"
        ));
    }
    let lib_dir = Path::new(&libpython).parent().map(Path::to_path_buf);
    if !BUILD_PYTHON_LIB_DIR.is_empty()
        && !lib_dir
            .as_deref()
            .is_some_and(|d| same_dir(d, Path::new(BUILD_PYTHON_LIB_DIR)))
    {
        warnings.push(format!(
            "loaded {libpython}, but affect-proc was linked against the libpython in \
             {BUILD_PYTHON_LIB_DIR} (is the rpath of build.rs missing from this binary?)"
        ));
    }
    if !same_dir(Path::new(&prefix), &venv.dir) {
        let site_packages = venv
            .dir
            .join("lib")
            .join(format!("python{major}.{minor}"))
            .join("site-packages");
        py.import("site")
            .and_then(|site| site.call_method1("addsitedir", (site_packages.clone(),)))
            .map_err(err)?;
        warnings.push(format!(
            "sys.prefix is {prefix}, not the venv {}; added {} with site.addsitedir",
            venv.dir.display(),
            site_packages.display()
        ));
    }
    for w in &warnings {
        tracing::warn!(target: "affect_proc::live", "embedded Python: {w}");
    }
    Ok(PythonInfo {
        version,
        libpython,
        prefix,
        venv: venv.dir.clone(),
        sys_path: Vec::new(),
        interpreter_ms,
        warnings,
    })
}

/// Put `dirs` at the front of `sys.path` (in order), then `$PYTHONPATH`'s entries,
/// skipping those already present. Returns the new `sys.path`.
fn extend_sys_path(py: Python<'_>, dirs: &[PathBuf]) -> PyResult<Vec<String>> {
    let path = py.import("sys")?.getattr("path")?.cast_into::<PyList>()?;
    let mut wanted: Vec<String> = dirs
        .iter()
        .map(|d| d.to_string_lossy().into_owned())
        .collect();
    if let Some(pp) = std::env::var_os("PYTHONPATH") {
        wanted.extend(
            std::env::split_paths(&pp)
                .filter(|p| !p.as_os_str().is_empty())
                .map(|p| p.to_string_lossy().into_owned()),
        );
    }
    let mut at = 0;
    for d in wanted {
        if !path.contains(&d)? {
            path.insert(at, d)?;
            at += 1;
        }
    }
    path.extract()
}

/// Put the `--python-path` directories `python_path` and the package directory of
/// `affectrl_face` (if found) on `sys.path` ([`extend_sys_path`]). Returns the package
/// directory and the new `sys.path`.
pub(super) fn face_sys_path(
    py: Python<'_>,
    python_path: &[PathBuf],
) -> PyResult<(Option<PathBuf>, Vec<String>)> {
    let package_dir = find_package_dir();
    let mut dirs = python_path.to_vec();
    dirs.extend(package_dir.clone());
    let sys_path = extend_sys_path(py, &dirs)?;
    Ok((package_dir, sys_path))
}
