//! Property tests: the map and config parsers and the message validators take any input
//! (random text, random edits of valid input, random bytes as a received message) and
//! answer with a value or an error, never a panic. The number of inputs each property
//! runs is `CASES` (the count reported in the hardening note is CASES × properties).

use affectrl_shared::config::Config;
use affectrl_shared::map::{Map, COMPACT_MAP};
use affectrl_shared::messages::{Act, AffectMsg, Control, Transition, TrialRecordMsg, ViewMsg};
use proptest::prelude::*;

const CASES: u32 = 3000;

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: CASES,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A message received from shared memory as raw bytes. Every message type is
/// `#[repr(C)]` with only integer, float and array-of-those fields, so any bytes are a
/// valid value: exactly what a malicious or broken peer can put there.
fn message_from<T: Copy>(bytes: &[u8]) -> T {
    assert!(bytes.len() >= std::mem::size_of::<T>());
    // SAFETY: `bytes` holds at least size_of::<T>() bytes and T has no invalid bit
    // patterns (see above); read_unaligned needs no alignment.
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) }
}

fn map_text() -> impl Strategy<Value = String> {
    // Maps from the map alphabet (and a few strangers), ragged or not.
    proptest::collection::vec(
        proptest::collection::vec(
            prop_oneof![
                Just('#'),
                Just('.'),
                Just('S'),
                Just('F'),
                Just('E'),
                Just(' '),
                Just('x')
            ],
            0..14,
        ),
        0..12,
    )
    .prop_map(|rows| {
        rows.into_iter()
            .map(|r| r.into_iter().collect::<String>())
            .collect::<Vec<_>>()
            .join("\n")
    })
}

/// An error is one line (it may quote the input, escaped).
fn one_line<T, E: std::fmt::Display>(r: Result<T, E>) -> Result<(), TestCaseError> {
    if let Err(e) = r {
        let e = e.to_string();
        prop_assert!(
            !e.contains('\n') && !e.contains('\r'),
            "not one line: {:?}",
            e
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn the_map_parser_never_panics_on_map_like_text(text in map_text()) {
        one_line(Map::parse(&text))?;
    }

    #[test]
    fn the_map_parser_never_panics_on_any_text(text in "\\PC{0,300}") {
        one_line(Map::parse(&text))?;
    }

    #[test]
    fn the_map_parser_never_panics_on_edits_of_a_valid_map(
        at in 0usize..COMPACT_MAP.len(), c in any::<char>()
    ) {
        let mut chars: Vec<char> = COMPACT_MAP.chars().collect();
        let at = at % chars.len();
        chars[at] = c;
        one_line(Map::parse(&chars.into_iter().collect::<String>()))?;
    }

    #[test]
    fn the_config_parser_never_panics_on_any_text(text in "\\PC{0,400}") {
        one_line(Config::from_toml(&text, "fuzz.toml"))?;
    }

    #[test]
    fn the_config_parser_never_panics_on_edited_values(
        line in 0usize..400, value in prop_oneof![
            Just("1e30".to_string()), Just("-1e30".to_string()), Just("nan".to_string()),
            Just("inf".to_string()), Just("-0".to_string()), Just("0".to_string()),
            Just("4294967296".to_string()), Just("-1".to_string()), Just("\"\"".to_string()),
            Just("[]".to_string()), Just("true".to_string()), any::<i64>().prop_map(|v| v.to_string()),
            any::<f64>().prop_map(|v| format!("{v:?}")),
        ]
    ) {
        // Take the default config as TOML and put `value` in one of its `key = value` lines.
        let text = Config::default().to_toml();
        let lines: Vec<&str> = text.lines().collect();
        let keys: Vec<usize> = lines
            .iter()
            .enumerate()
            .filter(|(_, l)| l.contains(" = ") && !l.trim_start().starts_with('#') && !l.contains("\"\"\""))
            .map(|(i, _)| i)
            .collect();
        let i = keys[line % keys.len()];
        let key = lines[i].split(" = ").next().unwrap();
        let edited: Vec<String> = lines
            .iter()
            .enumerate()
            .map(|(j, l)| if j == i { format!("{key} = {value}") } else { l.to_string() })
            .collect();
        let parsed = Config::from_toml(&edited.join("\n"), "fuzz.toml");
        if let Err(e) = &parsed {
            prop_assert!(!e.to_string().contains('\n'), "not one line: {:?}", e.to_string());
        }
        if let Ok(c) = parsed {
            // Whatever parses has passed validation: it must validate again.
            prop_assert!(c.validate().is_ok());
        }
    }

    #[test]
    fn message_validators_never_panic_on_any_bytes(
        bytes in proptest::collection::vec(any::<u8>(), 512), trials in any::<u32>(), cap in any::<u32>()
    ) {
        let _ = message_from::<Act>(&bytes).validate();
        let _ = message_from::<Transition>(&bytes).validate();
        let _ = message_from::<ViewMsg>(&bytes).validate();
        let _ = message_from::<AffectMsg>(&bytes).validate();
        let _ = message_from::<TrialRecordMsg>(&bytes).validate(trials, cap);
        let c = message_from::<Control>(&bytes);
        let _ = format!("{c:?}");
    }
}
