//! Failing stages: the run stops at the first failure, or with `--keep-going` finishes every
//! stage that does not depend on it; either way exit code 1 and the error named (issue 2).

mod common;

use std::path::Path;

use common::{digests, scratch, softq, stderr, stdout};

const SPEC: &str = r#"
[experiment]
name = "failing"
title = "Failure fixture"
reproduces = ["Fig. expert"]

[grid]
"stage.gait.periods" = [1, 2, 3]

[stage.gait]
kind = "gait_table"
robot = "robots/softq.toml"

[stage.inverse]
kind = "tendon_inverse"
from = "gait"
"#;

/// Makes every `tendon_inverse` stage fail: its cache folder is a plain file, so the stage's
/// temporary folder cannot be created.
fn prepare(dir: &Path) -> String {
    std::fs::create_dir_all(dir.join("results/cache")).unwrap();
    std::fs::write(dir.join("results/cache/tendon_inverse"), b"not a folder").unwrap();
    let spec = dir.join("failing.toml");
    std::fs::write(&spec, SPEC).unwrap();
    spec.to_str().unwrap().to_string()
}

#[test]
fn a_failure_stops_the_run() {
    let dir = scratch("fail_stop");
    let spec = prepare(&dir);
    let out = softq(&dir, &["run", &spec, "--jobs", "1"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("FAILED   tendon_inverse") && err.contains("error: stage tendon_inverse"),
        "{err}"
    );
    // jobs = 1 runs gait(1), then its inverse fails and nothing else starts.
    assert_eq!(digests(&dir.join("results")).len(), 1, "{err}");
    assert!(
        !dir.join("results/failing").exists(),
        "an incomplete experiment was rendered"
    );
}

#[test]
fn keep_going_finishes_the_independent_rest() {
    let dir = scratch("fail_keep_going");
    let spec = prepare(&dir);
    let out = softq(&dir, &["run", &spec, "--jobs", "2", "--keep-going"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("error: 3 stage(s) failed; first: stage tendon_inverse"),
        "{}",
        stderr(&out)
    );
    assert!(
        stdout(&out).contains("6 stage(s): 3 computed, 0 cached"),
        "{}",
        stdout(&out)
    );
    assert_eq!(
        digests(&dir.join("results")).len(),
        3,
        "all three gait tables finished"
    );
}
