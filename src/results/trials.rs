//! One trial's outcome, a row of `trials.csv`: the record every path (in-process runs,
//! the process trio, merges) writes and every reader (statistics, resume) reads. The
//! file is written and read with the `csv` crate through serde; the bytes are those of
//! the hand-written format before it (`censored` as 0/1, `wall_s` with 6 decimals, `\n`
//! line ends), so older results folders still resume.

use affectrl_shared::config::Setting;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::io::{Read, Write};
use thiserror::Error;

/// One trial's outcome (a row of trials.csv).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    pub setting: Setting,
    pub run: u32,
    pub trial: u32,
    pub steps: u32,
    /// The trial hit the step cap without finding food.
    #[serde(serialize_with = "zero_one", deserialize_with = "from_zero_one")]
    pub censored: bool,
    /// Steps on which a social reward (given or learned) was applied.
    pub social_steps: u32,
    /// Steps whose judgement never arrived (counted as neutral).
    pub missing_affect: u32,
    #[serde(serialize_with = "six_decimals")]
    pub wall_s: f64,
}

/// A row of trials.csv that does not parse; says which field (by name) is wrong.
#[derive(Debug, Error)]
#[error("{0}")]
pub struct RowError(String);

fn zero_one<S: Serializer>(v: &bool, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_u8(u8::from(*v))
}

fn from_zero_one<'de, D: Deserializer<'de>>(d: D) -> Result<bool, D::Error> {
    match String::deserialize(d)?.as_str() {
        "0" => Ok(false),
        "1" => Ok(true),
        other => Err(serde::de::Error::custom(format!(
            "field censored = {other:?} is not 0 or 1"
        ))),
    }
}

fn six_decimals<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{v:.6}"))
}

impl TrialRecord {
    /// The columns, in order.
    pub const FIELDS: [&'static str; 8] = [
        "setting",
        "run",
        "trial",
        "steps",
        "censored",
        "social_steps",
        "missing_affect",
        "wall_s",
    ];
    pub const CSV_HEADER: &'static str =
        "setting,run,trial,steps,censored,social_steps,missing_affect,wall_s";

    /// The row as trials.csv holds it, without the line end.
    pub fn to_csv(&self) -> String {
        let mut w = writer(Vec::new());
        w.serialize(self).expect("a record serialises");
        let mut bytes = w.into_inner().expect("writing to memory");
        bytes.pop();
        String::from_utf8(bytes).expect("the row is ASCII")
    }

    /// Parse a row written by `to_csv`; the error says which field is wrong.
    pub fn from_csv(line: &str) -> Result<TrialRecord, RowError> {
        let fields = line.trim_end().split(',').count();
        if fields != Self::FIELDS.len() {
            return Err(RowError(format!(
                "expected {} fields, found {fields}",
                Self::FIELDS.len()
            )));
        }
        let mut rows = reader(line.as_bytes(), false);
        let mut it = rows.deserialize::<TrialRecord>();
        match it.next() {
            Some(r) => r.map_err(row_error),
            None => Err(RowError("empty row".into())),
        }
    }
}

/// A writer of trials.csv rows (no header: [`write_header`] writes it, also for a file
/// without rows).
pub fn writer<W: Write>(w: W) -> csv::Writer<W> {
    csv::WriterBuilder::new()
        .has_headers(false)
        .terminator(csv::Terminator::Any(b'\n'))
        .from_writer(w)
}

/// Write the header line.
pub fn write_header<W: Write>(w: &mut csv::Writer<W>) -> csv::Result<()> {
    w.write_record(TrialRecord::FIELDS)
}

/// A reader of trials.csv rows, `header` saying whether the first line is the header.
pub fn reader<R: Read>(r: R, header: bool) -> csv::Reader<R> {
    csv::ReaderBuilder::new()
        .has_headers(header)
        .flexible(false)
        .from_reader(r)
}

/// A csv error as one line naming the field by its column name.
pub fn row_error(e: csv::Error) -> RowError {
    match e.kind() {
        csv::ErrorKind::Deserialize { err, .. } => {
            let field = err
                .field()
                .and_then(|i| TrialRecord::FIELDS.get(i as usize))
                .map_or_else(String::new, |f| format!("field {f}: "));
            let what = match err.kind() {
                csv::DeserializeErrorKind::Message(m) => m.clone(),
                other => other.to_string(),
            };
            RowError(format!("{field}{what}"))
        }
        csv::ErrorKind::UnequalLengths { len, .. } => RowError(format!(
            "expected {} fields, found {len}",
            TrialRecord::FIELDS.len()
        )),
        _ => RowError(e.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: 3000,
            failure_persistence: None,
            ..Default::default()
        })]

        /// Any line, and any edit of a valid row, is a row or an error naming the
        /// column, never a panic (3000 inputs each).
        #[test]
        fn a_row_parser_never_panics(line in "\\PC{0,120}") {
            let _ = TrialRecord::from_csv(&line);
        }

        #[test]
        fn an_edited_row_is_a_row_or_an_error(at in 0usize..40, c in proptest::prelude::any::<char>()) {
            let mut chars: Vec<char> = "c,3,17,420,1,5,1,0.250000".chars().collect();
            let at = at % chars.len();
            chars[at] = c;
            let _ = TrialRecord::from_csv(&chars.into_iter().collect::<String>());
        }
    }

    #[test]
    fn csv_round_trip() {
        let r = TrialRecord {
            setting: Setting::C,
            run: 3,
            trial: 17,
            steps: 420,
            censored: true,
            social_steps: 5,
            missing_affect: 1,
            wall_s: 0.25,
        };
        assert_eq!(TrialRecord::from_csv(&r.to_csv()).unwrap(), r);
        let e = TrialRecord::from_csv("c,3,17,x,0,0,0,0.1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("steps"), "{e}");
        let e = TrialRecord::from_csv("c,3,17,4,2,0,0,0.1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("censored") && e.contains("not 0 or 1"), "{e}");
        assert!(TrialRecord::from_csv("c,3,17")
            .unwrap_err()
            .to_string()
            .contains("expected 8 fields, found 3"));
    }

    /// The bytes of the hand-written format this replaced, so older folders resume.
    #[test]
    fn rows_are_the_bytes_of_the_old_format() {
        let r = TrialRecord {
            setting: Setting::None,
            run: 0,
            trial: 1,
            steps: 10_000,
            censored: false,
            social_steps: 0,
            missing_affect: 0,
            wall_s: 1.0 / 3.0,
        };
        assert_eq!(r.to_csv(), "none,0,1,10000,0,0,0,0.333333");
        let mut w = writer(Vec::new());
        write_header(&mut w).unwrap();
        w.serialize(r).unwrap();
        assert_eq!(
            String::from_utf8(w.into_inner().unwrap()).unwrap(),
            format!(
                "{}\nnone,0,1,10000,0,0,0,0.333333\n",
                TrialRecord::CSV_HEADER
            )
        );
    }
}
