//! Starting a live source on the Python thread: its classifier (the built-in
//! `affectrl_face.Classifier`, or a user's function) and its frames opened ([`setup`]),
//! then the frame loop run as one job ([`start`]); and the check that the classifier
//! loads at all ([`check_python`]).

use super::frame_loop::{Classify, FrameLoop, Setup};
use super::imports::{describe, import_face, is_module_not_found};
use super::interpreter::{claim, face_sys_path, python_thread, release, Job};
use crate::live::env::SETUP_HINT;
use crate::live::{LiveError, LiveOptions, LiveSource, LiveState, PythonInfo, StartTiming};
use affectrl_shared::source_spec::{FrameSpec, PythonFunction, SourceSpec};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::Path;
use std::sync::{mpsc, Arc};
use std::time::Instant;

fn setup<'py>(
    py: Python<'py>,
    spec: &SourceSpec,
    frames: &FrameSpec,
    options: &LiveOptions,
    venv: &Path,
) -> Result<(Setup<'py>, Vec<String>), LiveError> {
    let internal = |e: PyErr| LiveError::Internal {
        spec: spec.to_string(),
        message: describe(py, &e),
    };
    let (package_dir, sys_path) = face_sys_path(py, &options.python_path).map_err(internal)?;
    let mut timing = StartTiming::default();

    let t = Instant::now();
    let face = import_face(py, venv, package_dir.as_deref())?;
    let (classify, who) = match spec {
        SourceSpec::Python(PythonFunction { module, function }) => {
            let name = format!("python:{module}:{function}");
            let m = py.import(module.as_str()).map_err(|e| {
                LiveError::Classifier(match is_module_not_found(py, &e) {
                    Some(missing)
                        if module == &missing || module.starts_with(&format!("{missing}.")) =>
                    {
                        format!(
                            "{name}: no module named '{missing}' on sys.path (put it in \
                         affect-proc/python, a --python-path directory or PYTHONPATH)"
                        )
                    }
                    _ => format!("{name}: importing {module} failed: {}", describe(py, &e)),
                })
            })?;
            let f = m.getattr(function.as_str()).map_err(|_| {
                LiveError::Classifier(format!(
                    "{name}: module {module} has no attribute '{function}'"
                ))
            })?;
            if !f.is_callable() {
                let type_name = f
                    .get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default();
                return Err(LiveError::Classifier(format!(
                    "{name}: {module}.{function} is a {type_name}, not a function"
                )));
            }
            timing.import_ms = t.elapsed().as_secs_f64() * 1e3;
            (Classify::User(f), name)
        }
        _ => {
            timing.import_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let kwargs = classifier_kwargs(py, options).map_err(internal)?;
            let clf = face
                .getattr("Classifier")
                .and_then(|c| c.call((), Some(&kwargs)))
                .map_err(|e| {
                    let text = describe(py, &e);
                    if is_module_not_found(py, &e).is_some() || text.contains("ModelFileError") {
                        let hint = if text.contains("setup-python.sh") {
                            String::new()
                        } else {
                            format!("; {SETUP_HINT}")
                        };
                        LiveError::Packages(format!(
                            "the face classifier cannot load: {text}{hint}"
                        ))
                    } else {
                        LiveError::Classifier(format!("affectrl_face.Classifier(): {text}"))
                    }
                })?;
            timing.classifier_ms = t.elapsed().as_secs_f64() * 1e3;
            (
                Classify::Builtin(clf),
                "affectrl_face.Classifier".to_string(),
            )
        }
    };

    let t = Instant::now();
    let frame_spec = frames.to_string();
    let source = face
        .getattr("FrameSource")
        .and_then(|fs| fs.call_method1("open", (frame_spec.as_str(), options.image_fps)))
        .map_err(|e| {
            let is_source_error = face
                .getattr("SourceError")
                .ok()
                .and_then(|cls| e.value(py).is_instance(&cls).ok())
                .unwrap_or(false);
            if is_source_error {
                LiveError::Source(e.value(py).to_string())
            } else {
                LiveError::Source(format!("{frame_spec}: {}", describe(py, &e)))
            }
        })?;
    timing.open_ms = t.elapsed().as_secs_f64() * 1e3;
    Ok((
        Setup {
            frames: source,
            classify,
            description: format!("{frame_spec} → {who}"),
            who,
            timing,
        },
        sys_path,
    ))
}

/// The built-in classifier's keyword arguments (`detector`, `detect_width`,
/// `num_threads`) from `options`.
pub(super) fn classifier_kwargs<'py>(
    py: Python<'py>,
    options: &LiveOptions,
) -> PyResult<Bound<'py, PyDict>> {
    let kwargs = PyDict::new(py);
    kwargs.set_item("detector", options.detector.name())?;
    kwargs.set_item("detect_width", options.detect_width)?;
    kwargs.set_item("num_threads", options.num_threads)?;
    Ok(kwargs)
}

/// Start a live source (see `LiveSource::start`).
pub(crate) fn start(
    spec: &SourceSpec,
    frames: FrameSpec,
    options: &LiveOptions,
) -> Result<LiveSource, LiveError> {
    let (jobs, mut python, interpreter_ms) = python_thread(options.venv.as_deref())?;
    claim(&spec.to_string())?;
    let shared = Arc::new(LiveState::new());
    let (stream_tx, stream) = mpsc::sync_channel(options.stream_capacity.max(1));
    let (ready_tx, ready) =
        mpsc::sync_channel::<Result<(String, StartTiming, Vec<String>), LiveError>>(1);
    let (done_tx, done) = mpsc::sync_channel::<()>(1);
    let job: Job = {
        let spec = spec.clone();
        let options = options.clone();
        let shared = Arc::clone(&shared);
        let venv = python.venv.clone();
        Box::new(move |py: Python<'_>| {
            match setup(py, &spec, &frames, &options, &venv) {
                Err(e) => {
                    release();
                    let _ = ready_tx.send(Err(e));
                }
                Ok((s, sys_path)) => {
                    let _ = ready_tx.send(Ok((s.description.clone(), s.timing, sys_path)));
                    FrameLoop::new(py, &spec, &frames, &options, &shared, s, stream_tx).run();
                    release();
                }
            }
            let _ = done_tx.send(());
        })
    };
    if jobs.send(job).is_err() {
        release();
        return Err(LiveError::Internal {
            spec: spec.to_string(),
            message: "the Python thread has ended".into(),
        });
    }
    let (description, mut timing, sys_path) = match ready.recv() {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => return Err(e),
        Err(_) => {
            release();
            return Err(LiveError::Internal {
                spec: spec.to_string(),
                message: "the Python thread failed while setting up the source".into(),
            });
        }
    };
    timing.interpreter_ms = interpreter_ms;
    python.sys_path = sys_path;
    Ok(LiveSource {
        spec: spec.clone(),
        description,
        shared,
        stream,
        done,
        finished: false,
        last_generation: 0,
        python,
        timing,
    })
}

/// Start the interpreter if needed, import `affectrl_face` and build its `Classifier`,
/// without opening any frames: a check that the live sources can work here.
pub(crate) fn check_python(options: &LiveOptions) -> Result<(PythonInfo, StartTiming), LiveError> {
    let (jobs, mut python, interpreter_ms) = python_thread(options.venv.as_deref())?;
    claim("check_python")?;
    let (tx, rx) = mpsc::sync_channel(1);
    let opts = options.clone();
    let venv = python.venv.clone();
    let job: Job = Box::new(move |py: Python<'_>| {
        let result = (|| {
            let (package_dir, sys_path) =
                face_sys_path(py, &opts.python_path).map_err(|e| LiveError::Internal {
                    spec: "check".into(),
                    message: describe(py, &e),
                })?;
            let mut timing = StartTiming::default();
            let t = Instant::now();
            let face = import_face(py, &venv, package_dir.as_deref())?;
            timing.import_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            face.getattr("Classifier")
                .and_then(|c| c.call0())
                .map_err(|e| {
                    LiveError::Packages(format!(
                        "the face classifier cannot load: {}; {SETUP_HINT}",
                        describe(py, &e)
                    ))
                })?;
            timing.classifier_ms = t.elapsed().as_secs_f64() * 1e3;
            Ok((timing, sys_path))
        })();
        release();
        let _ = tx.send(result);
    });
    if jobs.send(job).is_err() {
        release();
        return Err(LiveError::Interpreter("the Python thread has ended".into()));
    }
    let (mut timing, sys_path) = rx.recv().map_err(|_| {
        LiveError::Interpreter("the Python thread failed during the check".into())
    })??;
    timing.interpreter_ms = interpreter_ms;
    python.sys_path = sys_path;
    Ok((python, timing))
}
