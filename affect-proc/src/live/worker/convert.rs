//! From Python values to Rust ones: a classifier's answer (the built-in classifier's
//! result dict, or a user function's mapping of expression name to intensity) as an
//! [`Outcome`], every value checked.

use super::imports::describe;
use crate::live::check::{self, shorten, Value};
use affectrl_shared::messages::Expression;
use pyo3::exceptions::PyKeyError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyMapping};

/// What one classification gave.
pub(super) enum Outcome {
    Classified {
        face: bool,
        intensities: [f32; Expression::COUNT],
        detect_ms: f32,
        classify_ms: f32,
        face_box: [u16; 4],
    },
    Invalid(String, f32),
    Exception(String, f32),
}

fn type_name(v: &Bound<'_, PyAny>) -> String {
    v.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

fn short_repr(v: &Bound<'_, PyAny>) -> String {
    v.repr()
        .map(|r| shorten(&r.to_string(), 60))
        .unwrap_or_else(|_| "<repr failed>".into())
}

fn to_value(v: &Bound<'_, PyAny>) -> Value {
    if !v.is_instance_of::<PyBool>() {
        if let Ok(x) = v.extract::<f64>() {
            return Value::Number(x);
        }
    }
    Value::NotNumber {
        type_name: type_name(v),
        repr: short_repr(v),
    }
}

/// Look up every expression in a mapping.
pub(super) fn mapping_values(
    py: Python<'_>,
    r: &Bound<'_, PyAny>,
) -> Result<[Value; Expression::COUNT], String> {
    let mut out: [Value; Expression::COUNT] = std::array::from_fn(|_| Value::Missing);
    if let Ok(d) = r.cast::<PyDict>() {
        for (slot, e) in out.iter_mut().zip(Expression::ALL) {
            match d.get_item(e.name()) {
                Ok(Some(v)) => *slot = to_value(&v),
                Ok(None) => {}
                Err(err) => {
                    return Err(format!(
                        "looking up '{}' raised {}",
                        e.name(),
                        describe(py, &err)
                    ))
                }
            }
        }
        return Ok(out);
    }
    if r.is_instance_of::<PyMapping>() {
        for (slot, e) in out.iter_mut().zip(Expression::ALL) {
            match r.get_item(e.name()) {
                Ok(v) => *slot = to_value(&v),
                Err(err) if err.is_instance_of::<PyKeyError>(py) => {}
                Err(err) => {
                    return Err(format!(
                        "looking up '{}' raised {}",
                        e.name(),
                        describe(py, &err)
                    ))
                }
            }
        }
        return Ok(out);
    }
    Err(format!(
        "returned {} {}, not a mapping of expression name to intensity",
        type_name(r),
        short_repr(r)
    ))
}

/// Check the dict of `affectrl_face.Classifier.classify`.
pub(super) fn builtin_result(py: Python<'_>, r: &Bound<'_, PyAny>) -> Outcome {
    let ms = |key: &str| -> f32 {
        r.get_item(key)
            .and_then(|v| v.extract::<f64>())
            .map_or(0.0, |v| if v.is_finite() { v as f32 } else { 0.0 })
    };
    let (detect_ms, classify_ms) = (ms("detect_ms"), ms("classify_ms"));
    let face = match r.get_item("face").and_then(|v| v.extract::<bool>()) {
        Ok(face) => face,
        Err(_) => {
            return Outcome::Invalid(
                format!(
                    "Classifier.classify returned {} without a boolean 'face'",
                    short_repr(r)
                ),
                classify_ms,
            )
        }
    };
    let values = match r.get_item("intensities") {
        Ok(m) => mapping_values(py, &m),
        Err(_) => Err("Classifier.classify returned no 'intensities'".to_string()),
    };
    // (x, y, w, h) in frame pixels, or None; anything else is no box.
    let face_box = r
        .get_item("box")
        .and_then(|b| b.extract::<Option<(i64, i64, i64, i64)>>())
        .ok()
        .flatten()
        .map_or([0; 4], |(x, y, w, h)| {
            [x, y, w, h].map(|v| v.clamp(0, i64::from(u16::MAX)) as u16)
        });
    match values.and_then(|v| check::intensities(&v)) {
        Ok(intensities) => Outcome::Classified {
            face,
            intensities,
            detect_ms,
            classify_ms,
            face_box,
        },
        Err(problem) => Outcome::Invalid(problem, classify_ms),
    }
}
