//! Every `affectrl …` command line that README.md and docs/*.md show parses: each is
//! run with `--help` appended (clap checks every argument and value before it prints
//! the help, and runs nothing), so the docs cannot drift from the CLI.

mod common;
use common::{affectrl, ROOT};
use std::path::Path;
use std::process::Command;

/// The `affectrl …` command lines of a Markdown text: lines of fenced code blocks and
/// inline code spans that start with `affectrl `, with `\` continuations joined and
/// trailing comments and `&` dropped.
fn commands(markdown: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_fence = false;
    let mut pending = String::new();
    for line in markdown.lines() {
        if line.trim_start().starts_with("```") {
            in_fence = !in_fence;
            continue;
        }
        if in_fence {
            let line = line.trim();
            let line = line.strip_prefix("$ ").unwrap_or(line);
            if pending.is_empty() && !line.starts_with("affectrl ") {
                continue;
            }
            if let Some(head) = line.strip_suffix('\\') {
                pending.push_str(head);
                pending.push(' ');
                continue;
            }
            pending.push_str(line);
            out.push(std::mem::take(&mut pending));
        } else {
            for (i, span) in line.split('`').enumerate() {
                if i % 2 == 1 && span.starts_with("affectrl ") {
                    out.push(span.to_string());
                }
            }
        }
    }
    out.into_iter()
        .map(|c| {
            let c = c.split(" # ").next().unwrap_or(&c).trim();
            c.trim_end_matches('&').trim().to_string()
        })
        .collect()
}

/// Split a command line into words (plain, '…' and "…" quoting; `A|B` choices and
/// `[…]` placeholders are left for clap to judge).
fn words(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut word = String::new();
    let mut quote = None;
    for c in line.chars() {
        match (quote, c) {
            (None, '\'' | '"') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, ' ') => {
                if !word.is_empty() {
                    out.push(std::mem::take(&mut word));
                }
            }
            _ => word.push(c),
        }
    }
    if !word.is_empty() {
        out.push(word);
    }
    out
}

fn doc_files() -> Vec<std::path::PathBuf> {
    let mut files = vec![Path::new(ROOT).join("README.md")];
    for dir in ["docs", "affect-proc/python"] {
        let Ok(entries) = std::fs::read_dir(Path::new(ROOT).join(dir)) else {
            continue;
        };
        let mut md: Vec<_> = entries
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "md"))
            .collect();
        md.sort();
        files.extend(md);
    }
    files
}

#[test]
fn the_extractor_finds_fenced_inline_and_continued_commands() {
    let md = "x `affectrl view --session ID` y\n```sh\naffectrl run --setting b \\\n  --runs 2   # two\ncargo x\naffectrl config &\n```\n";
    assert_eq!(
        commands(md),
        vec![
            "affectrl view --session ID",
            "affectrl run --setting b  --runs 2",
            "affectrl config"
        ]
    );
    assert_eq!(
        words("affectrl a 'b c' \"d\""),
        vec!["affectrl", "a", "b c", "d"]
    );
}

#[test]
fn every_affectrl_command_in_the_docs_parses() {
    let mut checked = 0;
    let mut failed = Vec::new();
    for file in doc_files() {
        let text = std::fs::read_to_string(&file).unwrap();
        for line in commands(&text) {
            let w = words(&line);
            let o = Command::new(affectrl())
                .args(&w[1..])
                .arg("--help")
                .output()
                .unwrap();
            checked += 1;
            if !o.status.success() {
                let why = String::from_utf8_lossy(&o.stderr);
                let why = why
                    .lines()
                    .find(|l| l.starts_with("error"))
                    .unwrap_or("")
                    .to_string();
                failed.push(format!("{}: `{line}`: {why}", file.display()));
            }
        }
    }
    assert!(
        checked >= 20,
        "only {checked} command lines found in the docs"
    );
    assert!(
        failed.is_empty(),
        "{} of {checked} documented command lines do not parse:\n{}",
        failed.len(),
        failed.join("\n")
    );
}
