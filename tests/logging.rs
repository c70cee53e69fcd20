//! One logging path: the workspace's code (everything but tests) writes to stderr only
//! through `affectrl_ipc::say!` (lines for the user, one write each) and `tracing`
//! (diagnostics, shown by the subscriber every binary installs with
//! `affectrl_ipc::cli::init_tracing`, as `RUST_LOG` says). A command's data goes to
//! stdout. See docs/architecture.md, "Logging".
//!
//! Scanned: every `.rs` file of the workspace outside `tests/` folders and `target/`,
//! without comments and without the items under `#[cfg(test)]`.

use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The macros that write to stderr behind the logging path's back.
const FORBIDDEN: [&str; 3] = ["eprintln!", "eprint!", "dbg!"];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if path.is_dir() {
            if name != "tests" && name != "target" && !name.to_string_lossy().starts_with('.') {
                rust_files(&path, out);
            }
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The lines of `text` that are code outside `#[cfg(test)]` items, numbered from 1,
/// with `//` comments cut off.
fn code_lines(text: &str) -> Vec<(usize, &str)> {
    let mut out = Vec::new();
    let mut lines = text.lines().enumerate();
    while let Some((i, line)) = lines.next() {
        let trimmed = line.trim_start();
        if trimmed.starts_with("#[cfg(test)]") {
            // Skip the item that follows: up to the line where its braces close, or
            // its `;` when it has none.
            let mut depth = 0i64;
            let mut opened = false;
            for (_, l) in lines.by_ref() {
                for c in l.chars() {
                    match c {
                        '{' => {
                            depth += 1;
                            opened = true;
                        }
                        '}' => depth -= 1,
                        _ => {}
                    }
                }
                if (opened && depth <= 0) || (!opened && l.trim_end().ends_with(';')) {
                    break;
                }
            }
            continue;
        }
        let code = match line.find("//") {
            Some(at) => &line[..at],
            None => line,
        };
        out.push((i + 1, code));
    }
    out
}

/// `file:line: text` for each forbidden macro in the code of `text`.
fn offences(file: &Path, text: &str) -> Vec<String> {
    code_lines(text)
        .into_iter()
        .filter(|(_, code)| {
            FORBIDDEN.iter().any(|m| {
                code.match_indices(m).any(|(at, _)| {
                    !code[..at]
                        .chars()
                        .next_back()
                        .is_some_and(|c| c.is_alphanumeric() || c == '_')
                })
            })
        })
        .map(|(n, code)| format!("{}:{n}: {}", file.display(), code.trim()))
        .collect()
}

#[test]
fn stderr_is_written_only_through_say_and_tracing() {
    let mut files = Vec::new();
    rust_files(Path::new(ROOT), &mut files);
    assert!(files.len() > 50, "found only {} Rust files", files.len());
    let found: Vec<String> = files
        .iter()
        .flat_map(|f| {
            let text =
                std::fs::read_to_string(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            offences(f.strip_prefix(ROOT).unwrap_or(f), &text)
        })
        .collect();
    assert!(
        found.is_empty(),
        "write a line for the user with affectrl_ipc::say!, a diagnostic with tracing \
         (docs/architecture.md, \"Logging\"):\n{}",
        found.join("\n")
    );
}

#[test]
fn every_binary_installs_the_log_subscriber() {
    let mut mains = vec![PathBuf::from(ROOT).join("src/main.rs")];
    for entry in std::fs::read_dir(ROOT).unwrap().flatten() {
        let bin = entry.path().join("src/bin");
        if let Ok(bins) = std::fs::read_dir(&bin) {
            mains.extend(bins.flatten().map(|b| b.path()));
        }
    }
    assert!(mains.len() >= 5, "found only {mains:?}");
    for main in &mains {
        let text = std::fs::read_to_string(main).unwrap();
        assert!(
            code_lines(&text)
                .iter()
                .any(|(_, code)| code.contains("affectrl_ipc::cli::init_tracing()")),
            "{} does not call affectrl_ipc::cli::init_tracing()",
            main.display()
        );
    }
}

#[test]
fn the_scan_sees_code_and_skips_comments_and_test_items() {
    let text = "fn a() {\n    eprintln!(\"x\");\n}\n// eprintln!(\"in a comment\")\n\
                #[cfg(test)]\nmod tests {\n    fn b() { dbg!(1); }\n}\nfn c() { eprint!(\"y\"); }\n\
                fn d() { affectrl_ipc::say!(\"z\"); }\n";
    let found = offences(Path::new("f.rs"), text);
    assert_eq!(
        found,
        [
            "f.rs:2: eprintln!(\"x\");",
            "f.rs:9: fn c() { eprint!(\"y\"); }"
        ]
    );
}
