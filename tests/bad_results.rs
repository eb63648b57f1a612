//! A results folder that cannot be used is refused with one clear line and loses nothing
//! (issue 2): locked by another run, an artifact that no longer matches its manifest or its
//! kind's columns, a full or read-only disk.

mod common;

use std::fs::File;
use std::path::Path;

use common::{scratch, snapshot_tree, softq, stderr};

fn expert_run(dir: &Path) {
    let out = softq(
        dir,
        &["run", "experiments/expert_gait.toml", "--profile", "quick"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

#[test]
fn a_locked_results_folder_is_refused() {
    let dir = scratch("locked");
    std::fs::create_dir_all(dir.join("results")).unwrap();
    let lock = File::create(dir.join("results/.lock")).unwrap();
    lock.try_lock().unwrap();
    let out = softq(
        &dir,
        &["run", "experiments/expert_gait.toml", "--profile", "quick"],
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out).replace(dir.to_str().unwrap(), "<dir>");
    assert_eq!(
        err.trim_end(),
        "error: <dir>/results: results folder is locked by another softq run, expected it to be free (wait for that run or pick another --results)"
    );
    assert!(
        snapshot_tree(&dir.join("results")).is_empty(),
        "something was written"
    );
    assert!(!dir.join("figures").exists());
    drop(lock);
    // A flock belongs to the open file description: a child that another test thread forks
    // while the lock is held keeps a copy of it until its exec closes it, which under load can
    // outlast the drop above (and a probe that takes the lock to see whether it is free is
    // itself copied into such a child). So the run that follows may still find it locked for
    // a moment: retry it (up to 100 times, 50 ms apart) while that is the only thing wrong.
    for attempt in 0.. {
        let out = softq(
            &dir,
            &["run", "experiments/expert_gait.toml", "--profile", "quick"],
        );
        if out.status.success() {
            break;
        }
        let locked = stderr(&out).contains("results folder is locked");
        assert!(locked && attempt < 100, "{}", stderr(&out));
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// The first cached stage folder of `kind` under `dir`'s results.
fn cached_stage(dir: &Path, kind: &str) -> std::path::PathBuf {
    std::fs::read_dir(dir.join("results/cache").join(kind))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path()
}

/// Reruns the quick expert gait on `dir`: it must be refused (exit code 2) with an error line
/// that `ok` accepts, and leave the results and figures as they were.
fn refused_and_unchanged(dir: &Path, ok: impl Fn(&str) -> bool) {
    let before = (
        snapshot_tree(&dir.join("results")),
        snapshot_tree(&dir.join("figures")),
    );
    let out = softq(
        dir,
        &["run", "experiments/expert_gait.toml", "--profile", "quick"],
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    let line = err
        .lines()
        .find(|l| l.starts_with("error: "))
        .expect("an error line");
    assert!(ok(line), "{line}");
    let after = (
        snapshot_tree(&dir.join("results")),
        snapshot_tree(&dir.join("figures")),
    );
    assert!(before == after, "results changed after a refused run");
}

/// A cached artifact that lacks a column its kind declares now (a code change that added the
/// column without bumping the kind's VERSION) is an input error naming the stage, the file and
/// the column: exit code 2, nothing rendered, nothing changed (issue 36).
#[test]
fn a_reused_artifact_lacking_a_declared_column_is_refused() {
    let dir = scratch("stale_artifact");
    expert_run(&dir);
    let stage = cached_stage(&dir, "gait_table");
    // The artifact as an older code would have written it: the table without its first
    // column, the manifest consistent with it (so only the declaration can tell).
    let pq = stage.join("table.parquet");
    let mut frame = softq::artifact::Frame::read_parquet(&pq).unwrap();
    let (dropped, _) = frame.columns.remove(0);
    frame.write(&stage, "table").unwrap();
    let manifest_path = stage.join("manifest.toml");
    let mut manifest: softq::artifact::Manifest =
        toml::from_str(&std::fs::read_to_string(&manifest_path).unwrap()).unwrap();
    for name in ["table.parquet", "table.csv"] {
        let sha = softq::artifact::file_sha256(&stage.join(name)).unwrap();
        manifest.files.insert(name.to_string(), sha);
    }
    manifest.digest = softq::artifact::digest::data_digest(&stage, &manifest.files).unwrap();
    std::fs::write(&manifest_path, toml::to_string(&manifest).unwrap()).unwrap();
    refused_and_unchanged(&dir, |line| {
        line.contains("table.parquet")
            && line.contains("stage gait_table ")
            && line.contains(&format!("lacks the declared column `{dropped}`"))
            && line.contains("bump `VERSION` of kind gait_table")
    });
}

#[test]
fn an_edited_or_truncated_artifact_is_refused_and_nothing_changes() {
    let dir = scratch("corrupt");
    expert_run(&dir);
    let csv = cached_stage(&dir, "gait_table").join("table.csv");
    let bytes = std::fs::read(&csv).unwrap();
    std::fs::write(&csv, &bytes[..bytes.len() / 2]).unwrap();
    refused_and_unchanged(&dir, |line| {
        line.contains(
            "table.csv: artifact does not match its manifest digest (edited or truncated)",
        )
    });
}

/// A full or a read-only results folder (tmpfs mounts, so root only: elsewhere the test says it
/// is skipped) is one clear error naming the path and the cause, and a full disk leaves no
/// half-written file behind.
#[test]
fn a_full_or_read_only_results_folder_is_a_clear_error() {
    let dir = scratch("full_or_ro");
    let mount = |opts: &str, at: &Path| {
        std::fs::create_dir_all(at).unwrap();
        std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", opts, "tmpfs"])
            .arg(at)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    let umount = |at: &Path| {
        let _ = std::process::Command::new("umount").arg(at).status();
    };
    let full = dir.join("full");
    if !mount("size=300k", &full) {
        // SOFTQ_STRICT=1 (set by .ci/run): CI cannot pass without this check.
        assert!(
            std::env::var("SOFTQ_STRICT").as_deref() != Ok("1"),
            "strict mode: cannot mount a tmpfs here (needs root), the check would be skipped"
        );
        eprintln!("skipped: cannot mount a tmpfs here (needs root)");
        return;
    }
    let out = softq(
        &full,
        &["run", "experiments/expert_walk.toml", "--profile", "quick"],
    );
    let err = stderr(&out);
    let strays: Vec<_> = snapshot_tree(&full)
        .into_iter()
        .map(|(p, _)| p.display().to_string())
        .filter(|p| p.contains(".tmp"))
        .collect();
    umount(&full);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("No space left on device"), "{err}");
    assert!(strays.is_empty(), "{strays:?}");

    let ro = dir.join("ro");
    assert!(mount("ro,size=64k", &ro));
    let out = softq(
        &ro,
        &["run", "experiments/expert_walk.toml", "--profile", "quick"],
    );
    umount(&ro);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("Read-only file system") && err.contains(&*ro.display().to_string()),
        "{err}"
    );
}
