//! SAC through the harness (issue 6): the point-mass experiment's quick profile (snapshot of
//! its summary and exact digests; wall times are measurements outside the digest), and a
//! post-training stage that starts from another stage's agent and replay buffer.

mod common;

use common::{csv_row, digest_lines, digests, scratch, softq, stderr, stdout};

#[test]
fn quick_point_mass_run_snapshot_and_digest() {
    let dir = scratch("sac_quick");
    let out = softq(
        &dir,
        &[
            "run",
            "experiments/sac_point_mass.toml",
            "--profile",
            "quick",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let md = std::fs::read_to_string(dir.join("results/sac_point_mass/summary.md")).unwrap();
    insta::assert_snapshot!("sac_point_mass_quick_summary", md);
    insta::assert_snapshot!(
        "sac_point_mass_quick_digests",
        digest_lines(&dir.join("results"))
    );
    for f in ["learning_curve.svg", "learning_curve.png", "training.svg"] {
        assert!(dir.join("figures/sac_point_mass").join(f).is_file(), "{f}");
    }
    // The agent is in the artifact, in PyTorch's names.
    let cache = dir.join("results/cache/train");
    let stage = std::fs::read_dir(&cache)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    for f in [
        "actor.safetensors",
        "critics.safetensors",
        "optimiser.safetensors",
        "agent.toml",
        "replay.safetensors",
        "timing.csv",
    ] {
        assert!(stage.join(f).is_file(), "{f} missing");
    }
    // Rerun in a fresh folder: same digests although wall times differ.
    let dir2 = scratch("sac_quick_again");
    let out = softq(
        &dir2,
        &[
            "run",
            "experiments/sac_point_mass.toml",
            "--profile",
            "quick",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        digests(&dir.join("results")),
        digests(&dir2.join("results"))
    );
}

const POST: &str = r#"
[experiment]
name = "post_fixture"
title = "Training then post-training from the saved agent"
reproduces = ["post-training mechanics"]

[stage.pre]
kind = "train"
env = { kind = "point_mass" }
sac = { batch = 16, widths = { critic_obs = [8, 8], critic_act = 8, critic_head = 4, actor_body = [8, 8], actor_branch = 4 } }
schedule = { episodes = 3, max_steps = 20, warmup_steps = 20, eval_every = 1, append_last_action = true }

[stage.post]
kind = "train"
from = "pre"
keep_replay = true
env = { kind = "point_mass" }
sac = { batch = 16, lr_critic = 1e-3, lr_actor = 5e-4, widths = { critic_obs = [8, 8], critic_act = 8, critic_head = 4, actor_body = [8, 8], actor_branch = 4 } }
schedule = { episodes = 2, max_steps = 20, warmup_steps = 0, eval_every = 1, append_last_action = true }

[[table]]
name = "post"
stage = "post"
"#;

#[test]
fn post_training_starts_from_the_saved_agent_and_replay() {
    let dir = scratch("sac_post");
    let spec = dir.join("post.toml");
    std::fs::write(&spec, POST).unwrap();
    let out = softq(&dir, &["run", spec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let row = csv_row(&dir.join("results/post_fixture/post.csv"), 0);
    let get = |n: &str| -> f64 { row(n).parse().unwrap() };
    // 2 episodes of 20 steps here, one update per step, on top of `pre`'s updates: 3 episodes
    // of 20 steps, updating from the step that ends the 20-step warm-up on (60 − 20 + 1 = 41).
    assert_eq!(get("episodes"), 2.0);
    assert_eq!(get("env_steps"), 40.0);
    assert_eq!(get("updates"), 41.0 + 40.0);

    // A starting agent whose shapes do not fit is refused with a stage error.
    let bad = POST.replacen(
        "schedule = { episodes = 2, max_steps = 20, warmup_steps = 0, eval_every = 1, append_last_action = true }",
        "schedule = { episodes = 2, max_steps = 20, warmup_steps = 0, eval_every = 1, append_last_action = false }",
        1,
    );
    let dir = scratch("sac_post_bad");
    let spec = dir.join("post.toml");
    std::fs::write(&spec, bad).unwrap();
    let out = softq(&dir, &["run", spec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("starting agent has 3×1"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn plan_estimates_the_training_still_to_run_from_its_counts() {
    // Quick point mass: 12 episodes of 100 steps, updates from the step that ends the 500-step
    // warm-up on: 1200 − 500 + 1 = 701 updates (the number the run's summary reports), no
    // simulator steps.
    let dir = scratch("sac_plan_estimate");
    let line = plan_line(
        &dir,
        &["experiments/sac_point_mass.toml", "--profile", "quick"],
        "estimate for the 1 training stage(s)",
    );
    assert!(line.contains(" 701 SAC updates ("), "{line}");
    assert!(line.contains(" 0 simulator steps ("), "{line}");
}

#[test]
fn plan_estimates_the_surrogate_fits_still_to_run_from_their_data() {
    // 10 sequences of 20 steps. The first fit holds out round(0.2 · 10) = 2 sequences and
    // trains on 8 · 20 = 160 transitions: ⌈160 / 32⌉ = 5 minibatches × 3 epochs = 15 steps.
    // The second takes the first 5 sequences, holds out 1 and trains on 80: 3 × 3 = 9.
    let spec = r#"
[experiment]
name = "fit_estimate_fixture"
title = "Two small fits"
reproduces = ["plan's fit estimate"]

[stage.data]
kind = "collect"
robot = "robots/softq.toml"
sequences = 10
steps = 20
data_seed = 0

[stage.fit_all]
kind = "fit"
from = "data"
arch = { kind = "dnn" }
fit = { epochs = 3, batch = 32, lr = 1e-3, holdout = 0.2 }

[stage.fit_half]
kind = "fit"
from = "data"
arch = { kind = "lstm", window = 2 }
sequences = 5
fit = { epochs = 3, batch = 32, lr = 1e-3, holdout = 0.2 }

[[table]]
name = "fits"
stage = "fit_all"
"#;
    let dir = scratch("sac_plan_fit_estimate");
    let path = dir.join("fits.toml");
    std::fs::write(&path, spec).unwrap();
    let line = plan_line(
        &dir,
        &[path.to_str().unwrap()],
        "estimate for the 2 surrogate fit(s)",
    );
    assert!(line.contains(" 24 training steps: "), "{line}");
}

/// The line of `softq plan ARGS` that starts with `start`.
fn plan_line(dir: &std::path::Path, args: &[&str], start: &str) -> String {
    let out = softq(dir, &[&["plan"], args].concat());
    assert!(out.status.success(), "{}", stderr(&out));
    let text = common::stdout(&out);
    text.lines()
        .find(|l| l.starts_with(start))
        .unwrap_or_else(|| panic!("no line `{start}…` in {text}"))
        .to_string()
}

/// A learning rate no one would choose makes SAC diverge: that stage stops with an error naming
/// it, its grid point, the episode and the quantity; with --keep-going the other seed finishes.
#[test]
fn a_diverging_trial_fails_alone_with_a_clear_message() {
    let spec = r#"
[experiment]
name = "diverge_fixture"
title = "One trial with an absurd critic learning rate"
reproduces = ["divergence handling"]

[grid]
"stage.sac.sac.lr_critic" = [1e-3, 1e38]

[stage.sac]
kind = "train"
env = { kind = "point_mass" }
sac = { batch = 16, widths = { critic_obs = [8, 8], critic_act = 8, critic_head = 4, actor_body = [8, 8], actor_branch = 4 } }
schedule = { episodes = 4, max_steps = 20, warmup_steps = 20, eval_every = 1, append_last_action = true }

[[table]]
name = "summary"
stage = "sac"
"#;
    let dir = scratch("sac_diverge");
    let path = dir.join("diverge.toml");
    std::fs::write(&path, spec).unwrap();
    let out = softq(
        &dir,
        &["run", path.to_str().unwrap(), "--jobs", "2", "--keep-going"],
    );
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("diverge_fixture/sac [stage.sac.sac.lr_critic=1e38]")
            && err.contains("diverged at episode")
            && (err.contains("is NaN") || err.contains("is inf")),
        "{err}"
    );
    assert!(
        stdout(&out).contains("2 stage(s): 1 computed"),
        "{}",
        stdout(&out)
    );
    assert_eq!(
        digests(&dir.join("results")).len(),
        1,
        "the sane trial finished"
    );
    // The experiment is rendered over the trial that finished, the failed one named, not
    // averaged in.
    let summary = std::fs::read_to_string(dir.join("results/diverge_fixture/summary.md")).unwrap();
    assert!(
        summary.contains("**Incomplete: 1 grid point(s) left out**")
            && summary.contains("[stage.sac.sac.lr_critic=1e38]"),
        "{summary}"
    );
    let table = std::fs::read_to_string(dir.join("results/diverge_fixture/summary.csv")).unwrap();
    assert_eq!(table.lines().count(), 2, "{table}");
}

/// A flipped byte in any file of a cached artifact — Parquet, safetensors, the manifest — is
/// refused with the file named and exit code 2; restoring the byte makes the run pass again.
#[test]
fn corrupted_cache_files_are_refused_with_the_path() {
    let dir = scratch("sac_corrupt");
    let run = || {
        softq(
            &dir,
            &[
                "run",
                "experiments/sac_point_mass.toml",
                "--profile",
                "quick",
            ],
        )
    };
    let out = run();
    assert!(out.status.success(), "{}", stderr(&out));
    let cache = dir.join("results/cache/train");
    let stage = std::fs::read_dir(&cache)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.join("manifest.toml").is_file())
        .unwrap();
    for file in [
        "episodes.parquet",
        "actor.safetensors",
        "replay.safetensors",
        "manifest.toml",
    ] {
        let path = stage.join(file);
        let good = std::fs::read(&path).unwrap();
        let mut bad = good.clone();
        let at = bad.len() / 2;
        bad[at] ^= 0x20;
        std::fs::write(&path, &bad).unwrap();
        let out = run();
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{file}: {err}");
        // A flipped manifest may still parse: then the files it lists differ, and the error
        // names the artifact's folder.
        let named = err.contains(file)
            || (file == "manifest.toml" && err.contains(&*stage.display().to_string()));
        assert!(named, "{file}: {err}");
        std::fs::write(&path, &good).unwrap();
    }
    let out = run();
    assert!(out.status.success(), "{}", stderr(&out));
}

const CHECKPOINTED: &str = r#"
[experiment]
name = "ckpt_fixture"
title = "A training stage long enough for checkpoints"
reproduces = ["checkpoint mechanics"]

[stage.sac]
kind = "train"
env = { kind = "point_mass" }
sac = { batch = 16, widths = { critic_obs = [8, 8], critic_act = 8, critic_head = 4, actor_body = [8, 8], actor_branch = 4 } }
schedule = { episodes = 12, max_steps = 20, warmup_steps = 20, eval_every = 3, append_last_action = true }

[[table]]
name = "summary"
stage = "sac"
"#;

/// `softq run` of the checkpoint fixture in `dir`.
fn run_checkpointed(
    dir: &std::path::Path,
    every: &str,
    fault: Option<usize>,
) -> std::process::Output {
    common::run_spec(dir, "ckpt.toml", CHECKPOINTED, every, fault)
}

/// A training stage killed inside its run resumes from its last checkpoint (every 2 of 12
/// episodes here) and ends with the bits of an uninterrupted run, with or without checkpoints.
#[test]
fn a_killed_training_stage_resumes_from_its_checkpoint_bit_identically() {
    let plain = scratch("ckpt_plain");
    let out = run_checkpointed(&plain, "0", None);
    assert!(out.status.success(), "{}", stderr(&out));
    let want = digests(&plain.join("results"));

    // Checkpoints on, uninterrupted: the same bits, and no checkpoint left once committed.
    // Its count of fault points sizes the kill below.
    let with = scratch("ckpt_with");
    let out = run_checkpointed(&with, "2", Some(0));
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(digests(&with.join("results")), want);
    let left: Vec<_> = std::fs::read_dir(with.join("results/cache/train"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(".ckpt-"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    let points: usize = stderr(&out)
        .lines()
        .find_map(|l| l.strip_prefix("fault points passed: "))
        .unwrap()
        .parse()
        .unwrap();

    // Killed at 80 % of those points (inside a late checkpoint), then resumed.
    let dir = scratch("ckpt_killed");
    let out = run_checkpointed(&dir, "2", Some(points * 4 / 5));
    assert!(!out.status.success(), "the kill did not happen");
    let out = run_checkpointed(&dir, "2", None);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    let at: usize = err
        .lines()
        .find_map(|l| l.split(" after episode ").nth(1))
        .and_then(|l| l.split(' ').next())
        .unwrap_or_else(|| panic!("no resume: {err}"))
        .parse()
        .unwrap();
    assert!(at >= 4 && at.is_multiple_of(2) && at < 12, "{err}");
    assert_eq!(digests(&dir.join("results")), want);
}
