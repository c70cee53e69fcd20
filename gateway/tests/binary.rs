//! The `affectrl-gateway` binary as `affectrl study` starts it: from a plan file it
//! listens on a free port of 127.0.0.1, says where on its first stdout line (with the
//! token), serves the participant's page only with that token, and ends cleanly when
//! its stdin closes, reporting the pages' latencies and the rejected messages last. A
//! plan it cannot read is one line naming the file and exit status 2.
//!
//! (`cargo test` builds the binary for this test, with the features of the rest of
//! the test build: the study's browser tests run the same binary.)

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn gateway() -> Command {
    Command::new(env!("CARGO_BIN_EXE_affectrl-gateway"))
}

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("affectrl-gateway-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// GET `path` from `addr`: the status code and the body.
fn get(addr: &str, path: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let code = text.split(' ').nth(1).unwrap().parse().unwrap();
    let body = text
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (code, body)
}

#[test]
fn the_gateway_says_where_it_listens_serves_only_with_its_token_and_ends_with_its_stdin() {
    let dir = scratch("binary");
    let plan = dir.join("plan.json");
    std::fs::write(
        &plan,
        r#"{"participant": "P9", "consent_text": "c", "instructions_text": "i",
            "consented": false, "social_step_s": 1.0, "total_s": 60.0, "done_s": 0.0,
            "runs_total": 1, "runs_done": 0, "break_s": 60.0, "wait_for_face": true,
            "no_face_warning_s": 5.0}"#,
    )
    .unwrap();
    let mut child = gateway()
        .arg("--plan")
        .arg(&plan)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first: serde_json::Value = serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap();
    assert_eq!(first["event"], "listening", "{first}");
    let addr = first["addr"].as_str().unwrap().to_string();
    assert!(addr.starts_with("127.0.0.1:"), "{addr}");
    let url = first["participant"].as_str().unwrap();
    let (_, token) = url.split_once("?t=").unwrap();
    assert_eq!(token.len(), 32, "{url}");
    assert!(token.chars().all(|c| c.is_ascii_hexdigit()), "{url}");
    assert_eq!(
        first["experimenter"].as_str().unwrap(),
        format!("http://{addr}/experimenter?t={token}")
    );

    let (code, body) = get(&addr, &format!("/participant?t={token}"));
    assert_eq!(code, 200, "{body}");
    assert!(body.contains("Teaching a robot with your face"), "{body}");
    let wrong: String = token
        .chars()
        .map(|c| if c == '0' { '1' } else { '0' })
        .collect();
    assert_eq!(get(&addr, &format!("/participant?t={wrong}")).0, 403);
    assert_eq!(get(&addr, "/participant").0, 403);

    // The study closes its stdin: the gateway ends, its last lines the pages' report.
    drop(child.stdin.take());
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "the gateway did not end when its stdin closed"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
    let rest: Vec<serde_json::Value> = lines
        .map_while(Result::ok)
        .map(|l| serde_json::from_str(&l).unwrap())
        .collect();
    let events: Vec<&str> = rest.iter().filter_map(|e| e["event"].as_str()).collect();
    assert_eq!(events, ["latency", "rejected"], "{rest:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_plan_it_cannot_read_is_one_line_naming_it() {
    let dir = scratch("bad-plan");
    let plan = dir.join("plan.json");
    std::fs::write(&plan, "{\"participant\": 3}").unwrap();
    let o = gateway()
        .arg("--plan")
        .arg(&plan)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with("affectrl-gateway: the plan ") && err.contains("plan.json"),
        "{err}"
    );
    let missing = dir.join("none.json");
    let o = gateway()
        .arg("--plan")
        .arg(&missing)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("reading the plan") && err.contains("none.json"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
