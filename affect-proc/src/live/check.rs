//! Checking what a classifier returned (the contract in affect-proc/python/README.md),
//! and rate-limiting the warnings about it. Pure Rust: the Python side only turns each
//! looked-up value into a [`Value`].

use affectrl_shared::messages::Expression;
use std::time::{Duration, Instant};

/// Expressions a classifier must report.
pub const REQUIRED: [Expression; 3] = [Expression::Happy, Expression::Fear, Expression::Neutral];

/// Values this far outside [0, 1] are rounding and are clamped; farther is an error.
pub const TOLERANCE: f64 = 1e-6;

/// One looked-up intensity.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// The key is absent.
    Missing,
    /// A real number (Python int, float or numpy scalar).
    Number(f64),
    /// Something else: its type name and a short repr.
    NotNumber { type_name: String, repr: String },
}

/// Check the values of the expressions, in `Expression` order, and return the
/// intensities, or every problem found (joined by "; ").
pub fn intensities(
    values: &[Value; Expression::COUNT],
) -> Result<[f32; Expression::COUNT], String> {
    let mut out = [0.0f32; Expression::COUNT];
    let mut problems: Vec<String> = Vec::new();
    for (e, v) in Expression::ALL.iter().zip(values) {
        match v {
            Value::Missing if REQUIRED.contains(e) => problems.push(format!(
                "missing key '{}' (happy, fear and neutral are required)",
                e.name()
            )),
            Value::Missing => {}
            Value::NotNumber { type_name, repr } => problems.push(format!(
                "'{}' is {type_name} {repr}, not a number",
                e.name()
            )),
            Value::Number(x) if !x.is_finite() => {
                problems.push(format!("'{}' is {x}, not a finite number", e.name()))
            }
            Value::Number(x) if *x < -TOLERANCE || *x > 1.0 + TOLERANCE => {
                problems.push(format!("'{}' is {x}, not in [0, 1]", e.name()))
            }
            Value::Number(x) => out[*e as usize] = x.clamp(0.0, 1.0) as f32,
        }
    }
    if problems.is_empty() {
        Ok(out)
    } else {
        Err(problems.join("; "))
    }
}

#[cfg_attr(not(feature = "python"), allow(dead_code))]
/// A short repr for messages: at most `max` characters, one line.
pub fn shorten(repr: &str, max: usize) -> String {
    let one_line: String = repr
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    if one_line.chars().count() <= max {
        one_line
    } else {
        let cut: String = one_line.chars().take(max.saturating_sub(3)).collect();
        format!("{cut}...")
    }
}

/// Lets the first warning through, then at most one per `interval`, counting those held
/// back.
#[derive(Debug, Clone)]
pub struct RateLimit {
    interval: Duration,
    last: Option<Instant>,
    suppressed: u64,
}

impl RateLimit {
    pub fn new(interval: Duration) -> RateLimit {
        RateLimit {
            interval,
            last: None,
            suppressed: 0,
        }
    }

    /// Some(number held back since the last one let through) if a warning may be
    /// emitted now; None if it is held back.
    pub fn allow(&mut self, now: Instant) -> Option<u64> {
        match self.last {
            Some(t) if now.duration_since(t) < self.interval => {
                self.suppressed += 1;
                None
            }
            _ => {
                self.last = Some(now);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> [Value; 7] {
        std::array::from_fn(|i| Value::Number(i as f64 / 10.0))
    }

    #[test]
    fn valid_values_map_into_expression_order() {
        let got = intensities(&good()).unwrap();
        assert_eq!(got[Expression::Fear as usize], 0.2);
        assert_eq!(got[Expression::Neutral as usize], 0.6);
        let mut v = good();
        v[Expression::Angry as usize] = Value::Missing; // optional
        v[Expression::Sad as usize] = Value::Number(1.0 + 1e-9); // rounding
        v[Expression::Surprise as usize] = Value::Number(-1e-9);
        let got = intensities(&v).unwrap();
        assert_eq!(got[Expression::Angry as usize], 0.0);
        assert_eq!(got[Expression::Sad as usize], 1.0);
        assert_eq!(got[Expression::Surprise as usize], 0.0);
    }

    #[test]
    fn each_kind_of_garbage_is_named() {
        let cases: [(Expression, Value, &str); 6] = [
            (
                Expression::Happy,
                Value::Number(f64::NAN),
                "'happy' is NaN, not a finite number",
            ),
            (
                Expression::Fear,
                Value::Number(-0.5),
                "'fear' is -0.5, not in [0, 1]",
            ),
            (
                Expression::Neutral,
                Value::Number(1.5),
                "'neutral' is 1.5, not in [0, 1]",
            ),
            (Expression::Fear, Value::Missing, "missing key 'fear'"),
            (
                Expression::Happy,
                Value::NotNumber {
                    type_name: "str".into(),
                    repr: "'0.5'".into(),
                },
                "'happy' is str '0.5', not a number",
            ),
            (
                Expression::Sad,
                Value::Number(f64::INFINITY),
                "'sad' is inf, not a finite",
            ),
        ];
        for (e, v, needle) in cases {
            let mut vals = good();
            vals[e as usize] = v;
            let msg = intensities(&vals).unwrap_err();
            assert!(msg.contains(needle), "{msg}");
        }
        let mut vals = good();
        vals[Expression::Happy as usize] = Value::Missing;
        vals[Expression::Fear as usize] = Value::Number(2.0);
        let msg = intensities(&vals).unwrap_err();
        assert!(
            msg.contains("'happy'") && msg.contains("'fear' is 2"),
            "{msg}"
        );
    }

    #[test]
    fn shorten_keeps_one_short_line() {
        assert_eq!(shorten("abc", 10), "abc");
        assert_eq!(shorten("a\nb", 10), "a b");
        assert_eq!(shorten(&"x".repeat(100), 10), "xxxxxxx...");
    }

    #[test]
    fn rate_limit_lets_one_through_per_interval_and_counts_the_rest() {
        let mut r = RateLimit::new(Duration::from_secs(5));
        let t0 = Instant::now();
        assert_eq!(r.allow(t0), Some(0));
        assert_eq!(r.allow(t0 + Duration::from_secs(1)), None);
        assert_eq!(r.allow(t0 + Duration::from_secs(4)), None);
        assert_eq!(r.allow(t0 + Duration::from_secs(6)), Some(2));
        assert_eq!(r.allow(t0 + Duration::from_secs(7)), None);
    }
}
