//! Importing the Python side and telling what went wrong in one line: a Python error as
//! "TypeName: message (at file:line in function)", and a failed import of
//! `affectrl_face` as the package to install or the directory to point at.

use crate::live::check::shorten;
use crate::live::env::SETUP_HINT;
use crate::live::LiveError;
use pyo3::exceptions::PyModuleNotFoundError;
use pyo3::intern;
use pyo3::prelude::*;
use std::path::Path;

/// "TypeName: message (at file:line in function)", one line.
pub(super) fn describe(py: Python<'_>, e: &PyErr) -> String {
    let mut text = e.to_string();
    if let Some(mut tb) = e.traceback(py) {
        while let Ok(next) = tb.getattr(intern!(py, "tb_next")) {
            match next.cast_into::<pyo3::types::PyTraceback>() {
                Ok(n) => tb = n,
                Err(_) => break,
            }
        }
        let at = (|| -> PyResult<String> {
            let line: u32 = tb.getattr("tb_lineno")?.extract()?;
            let code = tb.getattr("tb_frame")?.getattr("f_code")?;
            let file: String = code.getattr("co_filename")?.extract()?;
            let func: String = code.getattr("co_name")?.extract()?;
            Ok(format!(" (at {file}:{line} in {func})"))
        })();
        if let Ok(at) = at {
            text.push_str(&at);
        }
    }
    shorten(&text, 400)
}

pub(super) fn is_module_not_found(py: Python<'_>, e: &PyErr) -> Option<String> {
    if !e.is_instance_of::<PyModuleNotFoundError>(py) {
        return None;
    }
    e.value(py)
        .getattr("name")
        .and_then(|n| n.extract::<Option<String>>())
        .ok()
        .flatten()
}

/// Import `affectrl_face`, naming what to install when it fails.
pub(super) fn import_face<'py>(
    py: Python<'py>,
    venv: &Path,
    package_dir: Option<&Path>,
) -> Result<Bound<'py, PyModule>, LiveError> {
    py.import("affectrl_face")
        .map_err(|e| match is_module_not_found(py, &e) {
            Some(name) if name == "affectrl_face" => LiveError::Packages(format!(
                "cannot find the Python package affectrl_face ({}); set AFFECTRL_FACE_DIR to \
             the repository's affect-proc/python",
                match package_dir {
                    Some(d) => format!("not in {}", d.display()),
                    None => "no affect-proc/python above the executable or in the source tree"
                        .to_string(),
                }
            )),
            Some(name) => LiveError::Packages(format!(
                "the Python venv {} lacks the package '{}' needed by the face classifier \
             ({}); {SETUP_HINT}",
                venv.display(),
                name.split('.').next().unwrap_or(&name),
                describe(py, &e)
            )),
            None => LiveError::Packages(format!(
                "importing affectrl_face failed: {}; {SETUP_HINT}",
                describe(py, &e)
            )),
        })
}
