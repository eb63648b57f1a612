//! `softq migrate`: a reference whose `digests.csv` and cached manifests record digests of file
//! bytes (as every run did before data digests) becomes one named by data, from the cache,
//! computing nothing; a stage not in the cache keeps its digest of bytes and is still compared
//! by it; a cached artifact that is not the recorded result refuses the whole migration.

mod common;

use std::path::Path;

use common::{scratch, softq, stderr, stdout};
use softq::artifact::digest::files_digest;

fn quick_expert_run(dir: &Path) {
    let out = softq(
        dir,
        &["run", "experiments/expert_gait.toml", "--profile", "quick"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

/// The artifacts' manifest folders under `results/cache`.
fn stage_dirs(results: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for kind in std::fs::read_dir(results.join("cache")).unwrap().flatten() {
        for stage in std::fs::read_dir(kind.path()).unwrap().flatten() {
            if stage.path().join("manifest.toml").is_file() {
                out.push(stage.path());
            }
        }
    }
    out.sort();
    out
}

/// Rewrites a results folder as a run from before data digests wrote it: manifests without
/// `digest_of` whose `digest` is of the file bytes, and `digests.csv` with one `digest`
/// column holding that digest.
fn make_legacy(results: &Path) {
    for dir in stage_dirs(results) {
        let path = dir.join("manifest.toml");
        let mut m: toml::Table = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let files: std::collections::BTreeMap<String, String> = m["files"]
            .as_table()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), v.as_str().unwrap().to_string()))
            .collect();
        m.remove("digest_of");
        m.insert("digest".into(), files_digest(&files).into());
        std::fs::write(&path, toml::to_string(&m).unwrap()).unwrap();
    }
    let csv = results.join("expert_gait/digests.csv");
    let rows = softq::report::diff::parse_csv(&std::fs::read_to_string(&csv).unwrap());
    let mut text = String::from("stage,point,kind,hash,digest\n");
    for r in &rows[1..] {
        text.push_str(&format!("{},{},{},{},{}\n", r[0], r[1], r[2], r[3], r[5]));
    }
    std::fs::write(&csv, text).unwrap();
}

#[test]
fn a_reference_of_file_digests_is_named_by_data_from_the_cache_computing_nothing() {
    let dir = scratch("migrate");
    quick_expert_run(&dir);
    let results = dir.join("results");
    let fresh = std::fs::read_to_string(results.join("expert_gait/digests.csv")).unwrap();
    make_legacy(&results);
    let out = softq(&dir, &["migrate"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let n = stage_dirs(&results).len();
    assert!(
        stdout(&out).contains(&format!(
            "{n} stage row(s) named by data ({n} cached manifest(s) upgraded), 0 left"
        )),
        "{}",
        stdout(&out)
    );
    // The same file a run with data digests renders; the manifests name data again.
    assert_eq!(
        std::fs::read_to_string(results.join("expert_gait/digests.csv")).unwrap(),
        fresh
    );
    for d in stage_dirs(&results) {
        let text = std::fs::read_to_string(d.join("manifest.toml")).unwrap();
        assert!(text.contains("digest_of = \"data\""), "{text}");
    }
    // A second run finds everything cached and verified: nothing was computed.
    let again = softq(
        &dir,
        &["run", "experiments/expert_gait.toml", "--profile", "quick"],
    );
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(!stderr(&again).contains("computed "), "{}", stderr(&again));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_uncached_stage_keeps_its_file_digest_and_is_compared_by_it() {
    let dir = scratch("migrate_partial");
    quick_expert_run(&dir);
    let results = dir.join("results");
    make_legacy(&results);
    // The reference: the legacy results without one stage's artifact.
    let reference = dir.join("reference");
    std::fs::create_dir_all(reference.join("expert_gait")).unwrap();
    std::fs::copy(
        results.join("expert_gait/digests.csv"),
        reference.join("expert_gait/digests.csv"),
    )
    .unwrap();
    let removed = stage_dirs(&results)[0].clone();
    std::fs::rename(&removed, dir.join("aside")).unwrap();
    let out = common::command_from(&common::repo())
        .args([
            "--results",
            reference.to_str().unwrap(),
            "migrate",
            "--store",
        ])
        .arg(&results)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("1 left with a digest of file bytes"),
        "{}",
        stdout(&out)
    );
    let rows = softq::report::diff::parse_csv(
        &std::fs::read_to_string(reference.join("expert_gait/digests.csv")).unwrap(),
    );
    assert_eq!(
        rows[0],
        ["stage", "point", "kind", "hash", "digest", "files_digest"]
    );
    let hash = removed.file_name().unwrap().to_string_lossy().to_string();
    let row = rows.iter().find(|r| r[3] == hash).unwrap();
    assert!(row[4].is_empty() && row[5].len() == 64, "{row:?}");
    // A fresh run (data and file digests) against that reference: identical, the uncached
    // stage compared by its file bytes.
    std::fs::rename(dir.join("aside"), &removed).unwrap();
    let run = softq(
        &dir,
        &["run", "experiments/expert_gait.toml", "--profile", "quick"],
    );
    assert!(run.status.success(), "{}", stderr(&run));
    let diff = softq(&dir, &["diff", reference.to_str().unwrap()]);
    assert!(
        stdout(&diff).contains("identical, 0 differ"),
        "{}",
        stdout(&diff)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_cached_artifact_that_is_not_the_recorded_result_refuses_the_migration() {
    let dir = scratch("migrate_conflict");
    quick_expert_run(&dir);
    let results = dir.join("results");
    make_legacy(&results);
    let csv = results.join("expert_gait/digests.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    // One row records another result (its last 64 characters: the digest of bytes).
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let last = lines.len() - 1;
    let cut = lines[last].len() - 64;
    lines[last].replace_range(cut.., &"0".repeat(64));
    let forged = format!("{}\n", lines.join("\n"));
    std::fs::write(&csv, &forged).unwrap();
    let out = softq(&dir, &["migrate"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("1 stage(s) differ from the store, nothing written")
            && stderr(&out).contains("is not the result this file records"),
        "{}",
        stderr(&out)
    );
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), forged);
    let _ = std::fs::remove_dir_all(&dir);
}
