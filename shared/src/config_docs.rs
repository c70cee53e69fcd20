//! Each config key's doc line, for `affectrl config`: the `///` comments of the config
//! structs' fields (read from this crate's own source at compile time, so a key and its
//! doc cannot drift apart), written above each `key = value` line as a TOML comment.

const SOURCE: &str = include_str!("config.rs");

/// The struct that holds the keys of a TOML section.
fn struct_of(section: &str) -> Option<&'static str> {
    Some(match section {
        "" => "Config",
        "world" => "WorldConfig",
        "agent" => "AgentConfig",
        "social" => "SocialConfig",
        "social.a" | "social.b" | "social.c" => "SocialPeriod",
        "affect" => "AffectConfig",
        "experiment" => "ExperimentConfig",
        "ipc" => "IpcConfig",
        "supervise" => "SuperviseConfig",
        "checkpoint" => "CheckpointConfig",
        _ => return None,
    })
}

/// The doc comment of field `key` of `pub struct name`, as one line.
pub fn field_doc(name: &str, key: &str) -> Option<String> {
    let start = SOURCE.find(&format!("pub struct {name} {{"))?;
    let body = &SOURCE[start..];
    let body = &body[..body.find("\n}\n")?];
    let mut doc: Vec<&str> = Vec::new();
    for line in body.lines().skip(1) {
        let line = line.trim();
        if let Some(d) = line.strip_prefix("///") {
            doc.push(d.trim());
        } else if line.starts_with("#[") {
            // Attributes sit between a field's doc and the field.
        } else if let Some(rest) = line.strip_prefix("pub ") {
            if rest.split(':').next() == Some(key) {
                return (!doc.is_empty()).then(|| doc.join(" "));
            }
            doc.clear();
        } else {
            doc.clear();
        }
    }
    None
}

/// `toml` (a config as `Config::to_toml` writes it) with each key's doc line above it.
pub fn commented(toml: &str) -> String {
    let mut out = String::with_capacity(toml.len() * 2);
    let mut section = String::new();
    let mut in_multiline = false;
    for line in toml.lines() {
        let opens_or_closes = line.matches("\"\"\"").count() % 2 == 1;
        if !in_multiline {
            if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = name.to_string();
            } else if let Some((key, _)) = line.split_once(" = ") {
                if let Some(doc) = struct_of(&section).and_then(|s| field_doc(s, key.trim())) {
                    out.push_str("# ");
                    out.push_str(&doc);
                    out.push('\n');
                }
            }
        }
        if opens_or_closes {
            in_multiline = !in_multiline;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Config;

    #[test]
    fn every_key_of_the_default_config_has_its_doc_line() {
        for config in [Config::default(), Config::chapter_literal()] {
            let text = commented(&config.to_toml());
            let lines: Vec<&str> = text.lines().collect();
            let mut in_multiline = false;
            let mut keys = 0;
            for (i, line) in lines.iter().enumerate() {
                let toggles = line.matches("\"\"\"").count() % 2 == 1;
                if !in_multiline && line.contains(" = ") && !line.starts_with('#') {
                    keys += 1;
                    assert!(
                        i > 0 && lines[i - 1].starts_with("# ") && lines[i - 1].len() > 4,
                        "no doc line above {line:?}"
                    );
                }
                if toggles {
                    in_multiline = !in_multiline;
                }
            }
            assert!(keys > 40, "only {keys} keys");
            // The comments change nothing: the text reads back as the same config.
            assert_eq!(Config::from_toml(&text, "commented").unwrap(), config);
        }
    }

    #[test]
    fn a_field_doc_is_joined_into_one_line() {
        let doc = field_doc("AffectConfig", "source").unwrap();
        assert!(doc.starts_with("`oracle`, `noisy-oracle`"), "{doc}");
        assert!(!doc.contains('\n'));
        assert_eq!(field_doc("AffectConfig", "no_such_key"), None);
    }
}
