//! Same spec, same bits: across repeated runs, `--jobs 1` and `--jobs 2`, and a run killed
//! midway then resumed (issue 2).

mod common;

use std::path::Path;

use common::{digests, scratch, softq, stderr};

/// A grid of 3 × 2 gait tables, each followed by its inverse check: 12 stages.
const GRID: &str = r#"
[experiment]
name = "grid"
title = "Determinism fixture"
reproduces = ["Fig. expert"]

[grid]
"stage.gait.periods" = [1, 2, 3]
"stage.gait.ts" = [0.05, 0.025]

[stage.gait]
kind = "gait_table"
robot = "robots/softq.toml"

[stage.inverse]
kind = "tendon_inverse"
from = "gait"

[[table]]
name = "check"
stage = "inverse"
columns = ["max_err_alpha_b_rad", "max_err_z_l_mm"]

[profile.quick]
"grid" = { "stage.gait.periods" = [1] }
"#;

fn run(dir: &Path, extra: &[&str]) -> std::process::Output {
    let spec = dir.join("grid.toml");
    std::fs::write(&spec, GRID).unwrap();
    let mut args = vec!["run", spec.to_str().unwrap()];
    args.extend_from_slice(extra);
    softq(dir, &args)
}

#[test]
fn jobs_and_repetition_do_not_change_bits() {
    let a = scratch("det_jobs1");
    let b = scratch("det_jobs2");
    let out = run(&a, &["--jobs", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = run(&b, &["--jobs", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let (da, db) = (digests(&a.join("results")), digests(&b.join("results")));
    assert_eq!(da.len(), 12);
    assert_eq!(da, db);
    let table = |d: &Path| std::fs::read(d.join("results/grid/check.csv")).unwrap();
    assert_eq!(table(&a), table(&b));
}

#[test]
fn a_killed_run_resumes_to_the_same_bits() {
    let whole = scratch("det_whole");
    let out = run(&whole, &["--jobs", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));

    let broken = scratch("det_killed");
    let out = run(&broken, &["--jobs", "2", "--halt-after", "5"]);
    assert!(!out.status.success(), "the halted run should die");
    let partial = digests(&broken.join("results"));
    assert!(
        !partial.is_empty() && partial.len() < 12,
        "{} stages committed",
        partial.len()
    );
    let out = run(&broken, &["--jobs", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        digests(&whole.join("results")),
        digests(&broken.join("results"))
    );
    // No temporary folder survives the resumed run.
    for kind in std::fs::read_dir(broken.join("results/cache"))
        .unwrap()
        .flatten()
    {
        for entry in std::fs::read_dir(kind.path()).unwrap().flatten() {
            assert!(
                !entry.file_name().to_string_lossy().starts_with(".tmp-"),
                "{:?}",
                entry.path()
            );
        }
    }
}

#[test]
fn a_profile_can_shrink_the_grid() {
    let dir = scratch("det_quick_grid");
    let out = run(&dir, &["--profile", "quick"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        digests(&dir.join("results")).len(),
        4,
        "2 ts values × 1 period × 2 stages"
    );
}

#[test]
fn identical_stages_from_different_grid_points_are_one_node() {
    let dir = scratch("det_dedup");
    let spec = dir.join("seeds.toml");
    // gait_table uses no randomness, so its hash leaves the seed out: three seeds, one node.
    std::fs::write(
        &spec,
        GRID.replace("\"stage.gait.ts\" = [0.05, 0.025]", "seed = [0, 1, 2]"),
    )
    .unwrap();
    let out = softq(&dir, &["plan", spec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = common::stdout(&out);
    assert!(text.contains("6 stage(s), 6 to run, 0 cached"), "{text}");
    let first = text.lines().find(|l| l.contains("gait_table")).unwrap();
    assert!(
        first.contains("grid/gait [seed=0, stage.gait.periods=1]; grid/gait [seed=1"),
        "{first}"
    );
}

/// A run is priced stage by stage: `plan` puts each stage's price on its line, and the end of
/// the run sets each kind's measured stage time beside its estimate.
#[test]
fn stages_are_priced_before_and_measured_after() {
    let dir = scratch("det_priced");
    let spec = "experiments/surrogate_dataset_size.toml";
    let plan = softq(&dir, &["plan", spec, "--profile", "quick"]);
    assert!(plan.status.success(), "{}", stderr(&plan));
    let text = common::stdout(&plan);
    let collect = text
        .lines()
        .find(|l| l.trim_start().starts_with("collect"))
        .unwrap_or_else(|| panic!("no collect line in {text}"));
    let price = collect.split("to run").nth(1).unwrap_or("").trim_start();
    assert!(
        price
            .split(' ')
            .nth(1)
            .is_some_and(|u| ["s", "min", "h"].contains(&u)),
        "a price after `to run`: {collect}"
    );
    let run = softq(&dir, &["run", spec, "--profile", "quick"]);
    assert!(run.status.success(), "{}", stderr(&run));
    let text = common::stdout(&run);
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("collect") && l.contains("computed:"))
        .unwrap_or_else(|| panic!("no measured collect line in {text}"));
    assert!(line.contains("of stage time, estimate"), "{line}");
}

/// `plan` of several specs is the plan of the whole run: a stage two experiments share (the
/// fair comparison reuses gait_training's agents) is one node, priced once.
#[test]
fn plan_of_several_specs_counts_shared_stages_once() {
    let dir = scratch("det_plan_many");
    let count = |files: &[&str]| -> (String, usize) {
        let out = softq(&dir, &[&["plan"], files, &["--profile", "quick"]].concat());
        assert!(out.status.success(), "{}", stderr(&out));
        let head = common::stdout(&out).lines().next().unwrap().to_string();
        let n = head
            .split("): ")
            .nth(1)
            .and_then(|s| s.split(' ').next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no stage count in {head:?}"));
        (head, n)
    };
    let (gt, fc) = (
        "experiments/gait_training.toml",
        "experiments/fair_comparison.toml",
    );
    let (_, a) = count(&[gt]);
    let (_, b) = count(&[fc]);
    let (head, both) = count(&[gt, fc]);
    assert!(
        head.starts_with("gait_training, fair_comparison (profile quick)"),
        "{head}"
    );
    assert!(
        both > a.max(b) && both < a + b,
        "{a} + {b} stages, together {both}"
    );
}

/// A training run's weights do not depend on the thread count: products are split by output
/// rows only (issue 12). Batch 1024 makes the products large enough to be split.
#[test]
fn threads_do_not_change_a_training_run() {
    let run = |name: &str, threads: &str| {
        let dir = scratch(name);
        let out = softq(
            &dir,
            &[
                "--threads",
                threads,
                "run",
                "experiments/sac_point_mass.toml",
                "--profile",
                "quick",
                "--set",
                "stage.sac.sac.batch=1024",
                "--set",
                "stage.sac.schedule.warmup_steps=1024",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        let d = digests(&dir.join("results"));
        let actor = std::fs::read_dir(dir.join("results/cache/train"))
            .unwrap()
            .flatten()
            .map(|e| std::fs::read(e.path().join("actor.safetensors")).unwrap())
            .next()
            .unwrap();
        (d, actor)
    };
    let (d1, a1) = run("det_threads1", "1");
    assert_eq!(d1.len(), 1);
    // Two threads split each product in halves, three unevenly.
    for threads in ["2", "3"] {
        let (d, a) = run(&format!("det_threads{threads}"), threads);
        assert_eq!(d1, d, "digests differ with --threads {threads}");
        assert!(
            a1 == a,
            "actor weights differ between --threads 1 and --threads {threads}"
        );
    }
}
