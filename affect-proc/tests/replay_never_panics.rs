//! Property tests: a recording file of any content (random text, random edits and
//! truncations of a valid version-2 recording) opens as a recording or fails with an
//! error naming the file, never a panic. `CASES` inputs per property.

use affect_proc::replay::{Recording, Replay};
use proptest::prelude::*;
use std::path::{Path, PathBuf};

const CASES: u32 = 1000;

/// A small valid version-2 recording (header and three samples of two runs).
const VALID: &str = r#"{"format":"affectrl-affect","version":2,"source":"noisy-oracle","created_unix_s":1765640000,"expressions":["angry","disgust","fear","happy","sad","surprise","neutral"],"note":""}
{"seq":1,"agent":0,"trial":1,"step":3,"timestamp_ns":0,"intensities":[0,0,0,1,0,0,0],"face":1,"source":"noisy-oracle","at":{"run":0,"agent":0,"trial":1,"step":3,"seq":1}}
{"seq":2,"agent":0,"trial":1,"step":9,"timestamp_ns":0,"intensities":[0,0,1,0,0,0,0],"face":1,"source":"noisy-oracle","at":{"run":0,"agent":0,"trial":1,"step":11,"seq":2}}
{"seq":1,"agent":1,"trial":1,"step":4,"timestamp_ns":0,"intensities":[0,0,0,0,0,0,1],"face":1,"source":"oracle","at":{"run":1,"agent":1,"trial":1,"step":4,"seq":1}}
"#;

fn file(tag: &str, text: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("affectrl-replay-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(tag);
    std::fs::write(&p, text).unwrap();
    p
}

fn open_all(path: &Path) {
    match Recording::open(path) {
        Ok(r) => {
            for run in 0..3 {
                let _ = Replay::new(r.clone(), run);
            }
        }
        Err(e) => {
            let e = e.to_string();
            assert!(e.starts_with("replay file "), "{e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }
}

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: CASES,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn a_recording_of_random_bytes_is_an_error_not_a_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        open_all(&file("bytes.jsonl", &bytes));
    }

    #[test]
    fn an_edited_recording_is_a_recording_or_an_error(at in 0usize..VALID.len(), c in any::<char>(), cut in 0usize..VALID.len()) {
        let mut chars: Vec<char> = VALID.chars().collect();
        let at = at % chars.len();
        chars[at] = c;
        let text: String = chars.into_iter().collect();
        open_all(&file("edited.jsonl", text.as_bytes()));
        // A torn file: cut anywhere.
        let cut = VALID.char_indices().map(|(i, _)| i).find(|i| *i >= cut).unwrap_or(VALID.len());
        open_all(&file("torn.jsonl", &VALID.as_bytes()[..cut]));
    }

    #[test]
    fn a_recording_with_random_numbers_is_a_recording_or_an_error(
        run in any::<i64>(), trial in any::<i64>(), step in any::<i64>(), v in any::<f64>(), face in any::<i64>()
    ) {
        let line = format!(
            "{{\"seq\":1,\"agent\":0,\"trial\":{trial},\"step\":{step},\"timestamp_ns\":0,\"intensities\":[0,0,0,{v:?},0,0,0],\"face\":{face},\"source\":\"oracle\",\"at\":{{\"run\":{run},\"agent\":0,\"trial\":1,\"step\":3,\"seq\":1}}}}\n"
        );
        let header = VALID.lines().next().unwrap();
        open_all(&file("numbers.jsonl", format!("{header}\n{line}").as_bytes()));
    }
}

#[test]
fn the_valid_recording_opens() {
    let r = Recording::open(&file("valid.jsonl", VALID.as_bytes())).unwrap();
    assert_eq!(r.samples().len(), 3);
}
