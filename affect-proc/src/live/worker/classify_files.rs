//! A set of image files classified once each with the built-in classifier, in one job
//! on the Python thread (the `faces:DIR` source).

use super::imports::{describe, import_face};
use super::interpreter::{claim, face_sys_path, python_thread, release, Job};
use super::start::classifier_kwargs;
use crate::live::check::{self, Value};
use crate::live::{ClassifiedFiles, LiveError, LiveOptions};
use affectrl_shared::messages::Expression;
use pyo3::prelude::*;
use std::path::PathBuf;
use std::sync::mpsc;

/// Classify image files once each with the built-in classifier, in one call into
/// Python (`affectrl_face.faces.classify_files`), for the `faces:DIR` source. Returns
/// per file (face, intensities in `Expression` order) and the seconds Python spent
/// reading and classifying them. Fails with [`LiveError::Busy`] while a live source
/// runs (the Python thread is then in its frame loop).
pub(crate) fn classify_files(
    what: &str,
    paths: &[PathBuf],
    options: &LiveOptions,
) -> Result<ClassifiedFiles, LiveError> {
    let (jobs, python, _) = python_thread(options.venv.as_deref())?;
    claim(what)?;
    let (tx, rx) = mpsc::sync_channel(1);
    let opts = options.clone();
    let venv = python.venv.clone();
    let files: Vec<String> = paths
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let who = what.to_string();
    let job: Job = Box::new(move |py: Python<'_>| {
        let result = (|| -> Result<ClassifiedFiles, LiveError> {
            let internal = |e: PyErr| LiveError::Internal {
                spec: who.clone(),
                message: describe(py, &e),
            };
            let (package_dir, _) = face_sys_path(py, &opts.python_path).map_err(internal)?;
            import_face(py, &venv, package_dir.as_deref())?;
            let faces = py.import("affectrl_face.faces").map_err(internal)?;
            let kwargs = classifier_kwargs(py, &opts).map_err(internal)?;
            let r = faces
                .getattr("classify_files")
                .and_then(|f| f.call((files.clone(),), Some(&kwargs)))
                .map_err(|e| {
                    let image_error = faces
                        .getattr("ImageError")
                        .ok()
                        .and_then(|cls| e.value(py).is_instance(&cls).ok())
                        .unwrap_or(false);
                    if image_error {
                        LiveError::Source(format!("{who}: {}", e.value(py)))
                    } else {
                        LiveError::Classifier(format!("{who}: {}", describe(py, &e)))
                    }
                })?;
            let (rows, seconds): (Vec<(bool, Vec<f64>)>, f64) = r.extract().map_err(internal)?;
            if rows.len() != files.len() {
                return Err(LiveError::Internal {
                    spec: who.clone(),
                    message: format!("{} readings for {} files", rows.len(), files.len()),
                });
            }
            let mut readings = Vec::with_capacity(rows.len());
            for ((face, values), file) in rows.into_iter().zip(&files) {
                let values: Vec<Value> = values.into_iter().map(Value::Number).collect();
                let values: [Value; Expression::COUNT] =
                    values.try_into().map_err(|_| LiveError::Internal {
                        spec: who.clone(),
                        message: format!("{file}: not {} intensities", Expression::COUNT),
                    })?;
                let intensities = check::intensities(&values)
                    .map_err(|m| LiveError::Classifier(format!("{who}: {file}: {m}")))?;
                readings.push((face, intensities));
            }
            Ok(ClassifiedFiles { readings, seconds })
        })();
        release();
        let _ = tx.send(result);
    });
    if jobs.send(job).is_err() {
        release();
        return Err(LiveError::Interpreter("the Python thread has ended".into()));
    }
    rx.recv().map_err(|_| {
        LiveError::Interpreter(format!("the Python thread failed while reading {what}"))
    })?
}
