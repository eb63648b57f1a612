//! The cache contract checks itself. A stage's hash names its result: the store reuses an
//! artifact whenever the hash matches, so a change to a kind's code that changes its output
//! must bump the kind's `Stage::VERSION` (which changes the hash). Forgetting it silently
//! serves stale artifacts.
//!
//! This test runs every experiment's quick profile and compares each artifact's digest with
//! the ledger `tests/cache_ledger.txt` (`kind hash digest`, one line per stage):
//! - a hash the ledger knows with another digest fails — the output changed under the same
//!   hash: bump the kind's VERSION;
//! - a hash the ledger does not know (a new stage, or a bumped version) fails too, until it is
//!   recorded: `SOFTQ_UPDATE_LEDGER=1 cargo test --release --test cache_contract` adds new
//!   hashes and drops ones no longer produced, but never rewrites a known hash's digest.

mod common;

use std::collections::BTreeMap;
use std::path::PathBuf;

use common::{scratch, softq, stderr};

fn ledger_path() -> PathBuf {
    common::repo().join("tests/cache_ledger.txt")
}

/// `hash → (kind, digest)` of a ledger text.
fn parse_ledger(text: &str) -> BTreeMap<String, (String, String)> {
    text.lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            assert_eq!(f.len(), 3, "ledger line `{l}`: expected `kind hash digest`");
            (f[1].to_string(), (f[0].to_string(), f[2].to_string()))
        })
        .collect()
}

/// `hash → (kind, digest)` of every artifact a results folder holds.
fn produced(results: &std::path::Path) -> BTreeMap<String, (String, String)> {
    common::artifacts(results)
        .into_iter()
        .map(|(kind, hash, digest)| (hash, (kind, digest)))
        .collect()
}

/// What is wrong with `now` against `ledger`: changed digests under a known hash, then hashes
/// the ledger lacks.
fn problems(
    ledger: &BTreeMap<String, (String, String)>,
    now: &BTreeMap<String, (String, String)>,
) -> (Vec<String>, Vec<String>) {
    let mut changed = Vec::new();
    let mut unknown = Vec::new();
    for (hash, (kind, digest)) in now {
        match ledger.get(hash) {
            Some((_, known)) if known != digest => changed.push(format!(
                "{kind} {hash}: digest {digest}, the ledger says {known}; the stage's output \
                 changed but its hash did not: bump `VERSION` of kind `{kind}` (or of the kind upstream \
                 whose change reached it through an input)"
            )),
            Some(_) => {}
            None => unknown.push(format!("{kind} {hash} {digest}")),
        }
    }
    (changed, unknown)
}

#[test]
fn every_quick_artifact_matches_the_ledger() {
    let dir = scratch("cache_contract");
    let out = softq(&dir, &["reproduce", "--profile", "quick", "--jobs", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let now = produced(&dir.join("results"));
    assert!(
        now.len() >= 10,
        "the quick profile ran {} stages",
        now.len()
    );
    let text = std::fs::read_to_string(ledger_path()).unwrap_or_default();
    let ledger = parse_ledger(&text);
    let (changed, unknown) = problems(&ledger, &now);
    assert!(changed.is_empty(), "{}", changed.join("\n"));
    let stale = ledger.keys().filter(|h| !now.contains_key(*h)).count();
    if std::env::var_os("SOFTQ_UPDATE_LEDGER").is_some() {
        let mut lines: Vec<String> = now
            .iter()
            .map(|(h, (k, d))| format!("{k} {h} {d}"))
            .collect();
        lines.sort();
        let header = "# kind hash digest of every quick-profile stage (tests/cache_contract.rs)\n";
        std::fs::write(ledger_path(), format!("{header}{}\n", lines.join("\n"))).unwrap();
        return;
    }
    assert!(
        unknown.is_empty() && stale == 0,
        "the ledger lacks {} stage(s) and has {stale} no longer produced; record them with \
         `SOFTQ_UPDATE_LEDGER=1 cargo test --release --test cache_contract`:\n{}",
        unknown.len(),
        unknown.join("\n")
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_changed_digest_under_a_known_hash_is_refused() {
    let ledger = parse_ledger("gait_table aaaa 1111\ntrain bbbb 2222\n");
    let mut now = ledger.clone();
    now.insert("bbbb".into(), ("train".into(), "3333".into()));
    now.insert("cccc".into(), ("fit".into(), "4444".into()));
    let (changed, unknown) = problems(&ledger, &now);
    assert_eq!(changed.len(), 1);
    assert!(
        changed[0].contains("bump `VERSION` of kind `train`"),
        "{}",
        changed[0]
    );
    assert_eq!(unknown, ["fit cccc 4444"]);
}

/// The one-off that moved the ledger from digests of file bytes to digests of data without
/// trusting new code for the results: `SOFTQ_MIGRATE_LEDGER=<results folder>` names a quick
/// run made by the binary that wrote the old ledger; each ledger line whose artifact is there
/// with the same file bytes takes the artifact's data digest. Any other line refuses the
/// migration. After it, `every_quick_artifact_matches_the_ledger` recomputes every stage with
/// the new writers and must find the same data digests.
#[test]
#[ignore = "a one-off: needs SOFTQ_MIGRATE_LEDGER=<results of the old binary's quick run>"]
fn migrate_the_ledger_to_data_digests() {
    let old = PathBuf::from(std::env::var("SOFTQ_MIGRATE_LEDGER").expect("SOFTQ_MIGRATE_LEDGER"));
    let text = std::fs::read_to_string(ledger_path()).unwrap();
    let ledger = parse_ledger(&text);
    let mut lines = Vec::new();
    let mut refused = Vec::new();
    for (hash, (kind, digest)) in &ledger {
        let dir = old.join("cache").join(kind).join(hash);
        match softq::runner::digests(&dir) {
            Ok(d) if d.files.as_deref() == Some(digest.as_str()) => {
                lines.push(format!("{kind} {hash} {}", d.data.unwrap()))
            }
            Ok(d) => refused.push(format!(
                "{kind} {hash}: files {:?}, ledger {digest}",
                d.files
            )),
            Err(e) => refused.push(format!("{kind} {hash}: {e}")),
        }
    }
    assert!(refused.is_empty(), "{}", refused.join("\n"));
    lines.sort();
    let header = "# kind hash digest of every quick-profile stage (tests/cache_contract.rs)\n";
    std::fs::write(ledger_path(), format!("{header}{}\n", lines.join("\n"))).unwrap();
    eprintln!("{} ledger lines migrated", lines.len());
}
