//! The `world-proc` binary's shell: without a session id, or for a session that does
//! not exist, it ends with exit status 2 and one line saying what is wrong.
//!
//! (`cargo test` builds the binary for this test, with the features of the rest of
//! the test build: the tests that start sessions run the same binary.)

use std::process::Command;

fn world_proc(args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_world-proc"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn without_a_session_or_with_one_that_does_not_exist_it_says_so_and_exits_2() {
    let (code, err) = world_proc(&[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--session ID is required"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    let (code, err) = world_proc(&["--session", "nosuchwp1"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("nosuchwp1"), "{err}");
}
