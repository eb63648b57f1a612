//! `plan --emit slurm` end to end without a cluster: a stand-in `sbatch` on PATH runs each
//! submitted job array's tasks in order (waves are submitted in dependency order, so `afterok`
//! holds), and the digests equal a local run's. The test against a real one-node Slurm is
//! `scripts/slurm-test.sh`, which `.ci/run` calls.

mod common;

use std::os::unix::fs::PermissionsExt;
use std::process::Command;

use common::{digests, repo, scratch, softq, stderr, stdout};

/// Runs `--wrap` once per index of `--array=0-N` (or once), SLURM_ARRAY_TASK_ID set; prints a
/// job id like `sbatch --parsable`; logs every submission.
const FAKE_SBATCH: &str = r#"#!/usr/bin/env bash
set -euo pipefail
array=""; wrap=""; dep=""
for a in "$@"; do
  case "$a" in
    --array=*) array="${a#--array=}" ;;
    --wrap=*) wrap="${a#--wrap=}" ;;
    --dependency=*) dep="${a#--dependency=}" ;;
  esac
done
n=0; if [ -f "$SBATCH_LOG" ]; then n=$(wc -l < "$SBATCH_LOG"); fi
echo "job $n array=${array:-none} dependency=${dep:-none}" >> "$SBATCH_LOG"
if [ -n "$array" ]; then
  for i in $(seq "${array%-*}" "${array#*-}"); do SLURM_ARRAY_TASK_ID=$i sh -c "$wrap" >&2; done
else
  sh -c "$wrap" >&2
fi
echo "$n"
"#;

/// The quick profile with a collection of 201 sequences: 3 parts (blocks of 100), run as a job
/// array of their own before the collection's wave.
const SETS: [&str; 4] = [
    "--set",
    "stage.data.sequences=201",
    "--set",
    "stage.data.steps=10",
];

fn with_sets<'a>(args: &[&'a str]) -> Vec<&'a str> {
    [args, &SETS[..]].concat()
}

#[test]
fn the_emitted_slurm_script_runs_every_stage_in_waves() {
    let dir = scratch("slurm");
    let spec = "experiments/gait_training.toml";
    let out = softq(
        &dir,
        &with_sets(&["plan", spec, "--profile", "quick", "--emit", "slurm"]),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let script = stdout(&out);
    let waves = script.matches("# wave ").count() - script.matches("parts first").count();
    assert!(
        waves >= 4,
        "data → fit → mbrl → pt → eval_pt is 5 waves:\n{script}"
    );
    assert_eq!(
        script
            .matches("its stages' parts first: 3 part(s) of collect")
            .count(),
        1,
        "the collection's 3 blocks are one array before its wave:\n{script}"
    );

    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let sbatch = bin.join("sbatch");
    std::fs::write(&sbatch, FAKE_SBATCH).unwrap();
    std::fs::set_permissions(&sbatch, std::fs::Permissions::from_mode(0o755)).unwrap();
    std::fs::write(dir.join("submit.sh"), &script).unwrap();
    let log = dir.join("sbatch.log");
    let out = Command::new("bash")
        .arg(dir.join("submit.sh"))
        .current_dir(repo())
        .env(
            "PATH",
            format!("{}:{}", bin.display(), std::env::var("PATH").unwrap()),
        )
        .env("SOFTQ", env!("CARGO_BIN_EXE_softq"))
        .env("CPUS", "1")
        .env("SBATCH_LOG", &log)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The collection's job found its three parts saved and only assembled them.
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("resumed 201 of 201 sequences"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let submissions = std::fs::read_to_string(&log).unwrap();
    // Every wave, the collection's parts, the render.
    assert_eq!(submissions.lines().count(), waves + 2, "{submissions}");
    assert!(submissions.contains("array=0-2 "), "{submissions}");
    // Each wave after the first waits for the one before.
    for (i, line) in submissions.lines().enumerate().skip(1) {
        assert!(
            line.ends_with(&format!("dependency=afterok:{}", i - 1)),
            "{line}"
        );
    }
    assert!(dir
        .join("results/gait_training/comp_benchmark.csv")
        .is_file());

    // The same stages run locally give the same digests.
    let local = scratch("slurm-local");
    let out = softq(
        &local,
        &with_sets(&["run", spec, "--profile", "quick", "--jobs", "2"]),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        digests(&dir.join("results")),
        digests(&local.join("results"))
    );

    // A stage whose inputs are missing is refused, naming the input.
    let fresh = scratch("slurm-fresh");
    let wraps: Vec<&str> = script
        .lines()
        .filter_map(|l| l.strip_prefix("  --wrap=\"set -- "))
        .collect();
    // The first hash a job array lists.
    let first_hash = |wrap: &str| wrap.split([' ', ';']).next().unwrap().to_string();
    let last = first_hash(wraps.last().unwrap());
    let out = softq(
        &fresh,
        &with_sets(&["run", spec, "--profile", "quick", "--stage", &last]),
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("is not in"), "{}", stderr(&out));

    // A part the stage does not have is refused, naming the range.
    let data = first_hash(wraps[0]);
    let out = softq(
        &fresh,
        &with_sets(&[
            "run",
            spec,
            "--profile",
            "quick",
            "--stage",
            &data,
            "--part",
            "3",
        ]),
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("expected 0 to 2"), "{}", stderr(&out));
    for d in [dir, local, fresh] {
        let _ = std::fs::remove_dir_all(d);
    }
}
