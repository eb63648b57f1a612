//! Every number a spec can hold has a domain, checked when the spec loads (issue 38).
//!
//! - `every_declared_key_rejects_what_its_domain_excludes`: walks every numeric key of every
//!   stage kind, from the kinds' own declarations (`Stage::DOMAINS`), and writes NaN, ±inf, 0,
//!   a negative and a huge value into a copy of a committed stage of that kind — in the file
//!   and with `--set` — requiring `file:line:col: stage.<name>.<key>: expected …, found …` at
//!   the value for every value the domain excludes, and no such error for a value it admits
//!   (0 where it means "never", say). The table of kinds, keys and domains is a snapshot.
//! - `every_numeric_config_field_has_a_declared_domain`: every number in the resolved config of
//!   every stage of every committed spec and profile sits under a declared key, so that a new
//!   key cannot be added without its domain.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use softq::input::domain::Domain;
use softq::spec::{self, Profile};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The committed specs (their stages are the bases the walk edits).
fn experiments() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join("experiments"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

/// A committed stage of `kind` to edit for `path` (dotted, below the stage table): one where
/// the whole path exists, else one where its parent table does, else any of the kind. Returns
/// the spec's `experiment` and `stage` tables and the stage's name.
fn base(kind: &str, path: &str) -> (toml::Table, String) {
    let parent = path.rsplit_once('.').map(|(p, _)| p);
    let mut best: Option<(u8, toml::Table, String)> = None;
    for file in experiments() {
        let text = std::fs::read_to_string(&file).unwrap();
        let doc: toml::Table = toml::from_str(&text).unwrap();
        for (name, stage) in doc["stage"].as_table().unwrap() {
            if stage.get("kind").and_then(|k| k.as_str()) != Some(kind) {
                continue;
            }
            let has = |p: &str| p.split('.').try_fold(stage, |v, k| v.get(k)).is_some();
            let rank = if has(path) {
                0
            } else if parent.is_some_and(has) {
                1
            } else {
                2
            };
            if best.as_ref().is_none_or(|(r, _, _)| rank < *r) {
                let mut kept = toml::Table::new();
                kept.insert("experiment".into(), doc["experiment"].clone());
                kept.insert("stage".into(), doc["stage"].clone());
                best = Some((rank, kept, name.clone()));
            }
        }
    }
    let (_, doc, name) = best.unwrap_or_else(|| panic!("no committed stage of kind {kind}"));
    (doc, name)
}

/// Sets dotted `path` (a trailing `[]`: the first element of an array) under `table`,
/// creating the tables on the way.
fn set(table: &mut toml::Table, path: &str, value: toml::Value) {
    let (path, element) = match path.strip_suffix("[]") {
        Some(p) => (p, true),
        None => (path, false),
    };
    let mut parts: Vec<&str> = path.split('.').collect();
    let leaf = parts.pop().unwrap();
    let mut at = table;
    for p in parts {
        at = at
            .entry(p)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .unwrap();
    }
    let value = if element {
        let mut items = at
            .get(leaf)
            .and_then(|v| v.as_array())
            .cloned()
            .unwrap_or_else(|| vec![value.clone(), value.clone()]);
        items[0] = value;
        toml::Value::Array(items)
    } else {
        value
    };
    at.insert(leaf.to_string(), value);
}

/// The values every key is tried with: NaN, ±inf, 0, a negative and a huge value, each as
/// TOML writes it and as a number (for the domain's verdict), integers where a count is.
fn trials(domain: Domain) -> Vec<(String, f64, bool)> {
    let mut t: Vec<(String, f64, bool)> = vec![
        ("nan".into(), f64::NAN, false),
        ("inf".into(), f64::INFINITY, false),
        ("-inf".into(), f64::NEG_INFINITY, false),
        ("0".into(), 0.0, true),
        ("0.0".into(), 0.0, false),
        ("-1".into(), -1.0, true),
        ("-0.5".into(), -0.5, false),
        ("1e300".into(), 1e300, false),
        ("9223372036854775807".into(), 9.223372036854776e18, true),
    ];
    match domain {
        // One past the largest whole number, where TOML can write it.
        Domain::Whole { max, .. } if max < i64::MAX as u64 => {
            t.push(((max + 1).to_string(), (max + 1) as f64, true));
        }
        _ => {}
    }
    t
}

fn toml_value(text: &str) -> toml::Value {
    let doc: toml::Table = toml::from_str(&format!("v = {text}")).unwrap();
    doc["v"].clone()
}

/// 1-based (line, column) of the value of `leaf` in the TOML text's section `header`.
fn position(text: &str, header: &str, leaf: &str, element: bool) -> (usize, usize) {
    let start = text
        .find(&format!("\n{header}\n"))
        .unwrap_or_else(|| panic!("no section {header} in\n{text}"))
        + 1;
    let mut offset = start;
    for line in text[start..].lines() {
        if let Some(rest) = line.strip_prefix(&format!("{leaf} = ")) {
            let line_no = text[..offset].matches('\n').count() + 1;
            let mut col = leaf.chars().count() + 4;
            if element {
                assert!(rest.starts_with('['));
                col += 1 + rest[1..].len() - rest[1..].trim_start().len();
            }
            return (line_no, col);
        }
        offset += line.len() + 1;
    }
    panic!("no key {leaf} in section {header}");
}

fn dotted(key: &str) -> String {
    // TOML section names quote nothing here: every key is a bare word.
    key.to_string()
}

#[test]
fn every_declared_key_rejects_what_its_domain_excludes() {
    let dir = std::env::temp_dir().join(format!("softq-domains-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut table = String::from("| kind | key | domain |\n|---|---|---|\n");
    let (mut keys, mut rejected, mut admitted) = (0, 0, 0);
    let cwd = root();
    std::env::set_current_dir(&cwd).unwrap();
    for (kind, groups) in softq::stage::domains() {
        for (prefix, group) in groups.iter() {
            for key in group.iter() {
                let path = format!("{prefix}{}", key.path);
                keys += 1;
                writeln!(table, "| {kind} | {path} | {} |", key.domain.describe()).unwrap();
                let (doc, name) = base(kind, path.trim_end_matches("[]"));
                for (text, value, integer) in trials(key.domain) {
                    let admits = key.domain.admits(value, integer);
                    let want = format!(
                        "stage.{name}.{}: expected {}, found {text}",
                        path.trim_end_matches("[]"),
                        key.domain.describe()
                    );
                    // In the file.
                    let mut edited = doc.clone();
                    let stage = edited["stage"]
                        .as_table_mut()
                        .unwrap()
                        .get_mut(&name)
                        .unwrap()
                        .as_table_mut()
                        .unwrap();
                    set(stage, &path, toml_value(&text));
                    let spec_text = toml::to_string(&edited).unwrap();
                    let file = dir.join(format!("{kind}.toml"));
                    std::fs::write(&file, &spec_text).unwrap();
                    let loaded = spec::load(&file, Profile::Standard, &[]);
                    // Via --set, on the unedited base.
                    // (the tables on the key's way created, the key itself left out).
                    let mut parents = doc.clone();
                    let stage = parents["stage"]
                        .get_mut(&name)
                        .unwrap()
                        .as_table_mut()
                        .unwrap();
                    set(stage, &path, toml::Value::Integer(0));
                    let leaf_path = path.trim_end_matches("[]");
                    let mut at = stage;
                    let mut parts: Vec<&str> = leaf_path.split('.').collect();
                    let leaf = parts.pop().unwrap();
                    for p in parts {
                        at = at.get_mut(p).unwrap().as_table_mut().unwrap();
                    }
                    at.remove(leaf);
                    let base_file = dir.join(format!("{kind}-base.toml"));
                    std::fs::write(&base_file, toml::to_string(&parents).unwrap()).unwrap();
                    let set_arg = format!("stage.{name}.{}={text}", path.trim_end_matches("[]"));
                    let via_set = (!path.ends_with("[]")).then(|| {
                        spec::load(
                            &base_file,
                            Profile::Standard,
                            std::slice::from_ref(&set_arg),
                        )
                    });
                    let message = |r: &Result<spec::Experiment, softq::InputError>| match r {
                        Ok(_) => String::new(),
                        Err(e) => e.to_string(),
                    };
                    if admits {
                        admitted += 1;
                        for r in [Some(&loaded), via_set.as_ref()].into_iter().flatten() {
                            let m = message(r);
                            assert!(
                                !m.contains(&format!(
                                    "stage.{name}.{}:",
                                    path.trim_end_matches("[]")
                                )),
                                "{kind} {path} = {text} is in its domain ({}), yet: {m}",
                                key.domain.describe()
                            );
                        }
                    } else {
                        rejected += 1;
                        let (section_path, leaf) =
                            match path.trim_end_matches("[]").rsplit_once('.') {
                                Some((p, l)) => {
                                    (format!("[stage.{name}.{}]", dotted(p)), l.to_string())
                                }
                                None => (
                                    format!("[stage.{name}]"),
                                    path.trim_end_matches("[]").to_string(),
                                ),
                            };
                        let (line, col) =
                            position(&spec_text, &section_path, &leaf, path.ends_with("[]"));
                        // The value as the file spells it (TOML's writer may spell 1e300 out).
                        let written: String = spec_text.lines().nth(line - 1).unwrap()[col - 1..]
                            .chars()
                            .take_while(|c| !matches!(c, ',' | ']' | ' '))
                            .collect();
                        let want_file =
                            want.replace(&format!("found {text}"), &format!("found {written}"));
                        let expected = format!("{}:{line}:{col}: {want_file}", file.display());
                        assert_eq!(message(&loaded), expected, "{kind} {path} = {text}");
                        if let Some(r) = &via_set {
                            let m = message(r);
                            assert!(
                                m.starts_with(&format!("--set {set_arg}:"))
                                    && m.ends_with(&format!(": {want}")),
                                "{kind} {path} = {text} via --set: {m}"
                            );
                        }
                    }
                }
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    writeln!(
        table,
        "\n{keys} keys; {rejected} values rejected at their key, {admitted} admitted"
    )
    .unwrap();
    println!("{table}");
    insta::assert_snapshot!("domains", table);
}

/// Dotted paths of the numbers (and of the absent optional numbers, `null`) in a config's
/// JSON; an array of numbers is one path with `[]`.
fn numeric_leaves(prefix: &str, v: &serde_json::Value, out: &mut BTreeSet<String>) {
    match v {
        serde_json::Value::Number(_) | serde_json::Value::Null => {
            out.insert(prefix.to_string());
        }
        serde_json::Value::Array(items) if items.iter().all(|i| i.is_number()) => {
            out.insert(format!("{prefix}[]"));
        }
        serde_json::Value::Object(map) => {
            for (k, item) in map {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                numeric_leaves(&p, item, out);
            }
        }
        _ => {}
    }
}

/// Resolved-config fields that are no spec key: values a stage takes from its robot file
/// (whose own keys are checked where the robot file is read).
fn from_robot(path: &str) -> bool {
    const PREFIXES: [&str; 7] = [
        "robot.",
        "env.robot.",
        "env.options.",
        "collect.robot.",
        "collect.options.",
        "options.",
        "leg.",
    ];
    PREFIXES.iter().any(|p| path.starts_with(p)) || path.starts_with("gains.")
}

/// Resolved fields named apart from the spec key they come from: (kind, resolved, spec key).
/// The spec key must be declared; a field that is in neither list fails the test.
const RENAMED: &[(&str, &str, &str)] = &[
    ("collect", "collect.sequences", "sequences"),
    ("collect", "collect.steps", "steps"),
    ("collect", "collect.expert_fraction", "expert_fraction"),
    ("collect", "collect.hold_min", "hold[]"),
    ("collect", "collect.hold_max", "hold[]"),
    ("evaluate", "duration_s", "duration"),
    ("evaluate", "snapshots_s[]", "snapshots[]"),
    ("gait_table", "period_s", "period"),
    ("gait_table", "ts_s", "ts"),
    ("traverse", "hold_s", "hold"),
    ("traverse", "max_duration_s", "max_duration"),
    ("traverse", "start_distance_m", "start_distance"),
    ("traverse", "stop_distance_m", "stop_distance"),
];

fn covered(kind: &str, path: &str) -> bool {
    declared_somewhere(kind, path)
        || from_robot(path)
        || RENAMED.iter().any(|(k, resolved, key)| {
            *k == kind && *resolved == path && declared_somewhere(kind, key)
        })
}

fn declared_somewhere(kind: &str, path: &str) -> bool {
    softq::stage::domains()
        .into_iter()
        .filter(|(k, _)| *k == kind)
        .flat_map(|(_, groups)| groups.iter())
        .any(|(prefix, keys)| keys.iter().any(|k| format!("{prefix}{}", k.path) == path))
}

#[test]
fn every_numeric_config_field_has_a_declared_domain() {
    std::env::set_current_dir(root()).unwrap();
    let mut missing = BTreeSet::new();
    let mut seen = 0;
    for file in experiments() {
        for profile in [Profile::Standard, Profile::Quick, Profile::Paper] {
            let exp = spec::load(&file, profile, &[]).unwrap();
            for point in &exp.points {
                for st in &point.stages {
                    let json = serde_json::to_value(&st.config).unwrap();
                    let mut leaves = BTreeSet::new();
                    numeric_leaves("", &json, &mut leaves);
                    let kind = st.config.kind();
                    for leaf in leaves {
                        seen += 1;
                        if !covered(kind, &leaf) {
                            missing.insert(format!("{kind}: {leaf}"));
                        }
                    }
                }
            }
        }
    }
    assert!(seen > 0);
    assert!(
        missing.is_empty(),
        "numeric config fields without a declared domain (add a Key to the kind's DOMAINS):\n{}",
        missing.into_iter().collect::<Vec<_>>().join("\n")
    );
}

#[test]
fn every_numeric_flag_rejects_what_its_domain_excludes() {
    use softq::cli::flags;
    let bin = Path::new(env!("CARGO_BIN_EXE_softq"));
    for (flag, domain) in flags::ALL {
        let words: Vec<&str> = flag.split(' ').collect();
        let (name, sub) = words.split_last().unwrap();
        for (text, value, integer) in trials(*domain) {
            let mut cmd = std::process::Command::new(bin);
            cmd.current_dir(std::env::temp_dir());
            // A subcommand that parses the flag and does nothing costly with it: `check` of a
            // missing spec (exit 2 after parsing) for the global and run flags.
            match sub {
                [] if *name == "--threads" => {
                    cmd.args([&format!("{name}={text}"), "check", "nope.toml"])
                }
                [] => cmd.args(["run", "nope.toml", &format!("{name}={text}")]),
                words => cmd
                    .args(words.iter().copied())
                    .arg(format!("{name}={text}"))
                    .arg("--help"),
            };
            let out = cmd.output().unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            let want = format!("expected {}, found {text}", domain.describe());
            if domain.admits(value, integer) {
                assert!(!stderr.contains(&want), "{flag} {text}: {stderr}");
            } else {
                assert_eq!(out.status.code(), Some(2), "{flag} {text}: {stderr}");
                assert!(
                    stderr.contains(&format!("for '{name}")) && stderr.contains(&want),
                    "{flag} {text}: {stderr}"
                );
            }
        }
    }
}
