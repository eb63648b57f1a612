//! The paper's headline pipeline through the harness (issue 11), quick profile: MBRL on the
//! surrogate, post-training on the simulator, MFRL, the 12-motor baseline and the evaluation of
//! every agent — summary tables and exact digests snapshotted, figures written, and the
//! post-training rules read back from the artifacts.

mod common;

use common::{csv_column as column, csv_row, digest_lines, digests, scratch, softq, stderr};
use softq::gait::{expert_trot, EXPERT_PERIOD_S};

/// The folder of the only cached stage of `kind` whose manifest contains `needle` and not
/// `without` (config values it alone has: the cache does not record which spec stage a folder
/// serves).
fn stage_dir(
    results: &std::path::Path,
    kind: &str,
    needle: &str,
    without: Option<&str>,
) -> std::path::PathBuf {
    let mut hits = Vec::new();
    for e in std::fs::read_dir(results.join("cache").join(kind))
        .unwrap()
        .flatten()
    {
        let m = std::fs::read_to_string(e.path().join("manifest.toml")).unwrap();
        if m.contains(needle) && !without.is_some_and(|w| m.contains(w)) {
            hits.push(e.path());
        }
    }
    assert_eq!(
        hits.len(),
        1,
        "{kind} stages containing {needle:?}: {hits:?}"
    );
    hits.pop().unwrap()
}

#[test]
fn quick_gait_training_tables_digests_and_post_training_rules() {
    let dir = scratch("gait_quick");
    let args = [
        "run",
        "experiments/gait_training.toml",
        "--profile",
        "quick",
    ];
    let out = softq(&dir, &args);
    assert!(out.status.success(), "{}", stderr(&out));
    let results = dir.join("results");
    let mut tables = String::new();
    for t in [
        "comp_benchmark",
        "comp_benchmark_ranges",
        "convergence",
        "speed_and_swing",
        "mbrl_surrogate_vs_simulator",
        "after_the_handover",
    ] {
        let md = std::fs::read_to_string(results.join(format!("gait_training/{t}.md"))).unwrap();
        // Wall times are measurements: never in a results table.
        assert!(!md.contains("wall_s"), "{t}: {md}");
        tables.push_str(&format!("{t}\n{md}\n\n"));
    }
    insta::assert_snapshot!("gait_training_quick_tables", tables);
    // They go to `measured/`, one row per method as in the results table, with the paper's.
    let measured =
        std::fs::read_to_string(results.join("gait_training/measured/comp_benchmark_ranges.md"))
            .unwrap();
    let header = measured.lines().next().unwrap();
    assert_eq!(
        header,
        "| row | source | n | agent_wall_s [min, max] / mean | agent_wall_s mean [95 % CI] |"
    );
    assert!(
        measured.contains("| MBRL+PT | paper |  | [7.9, 19.8] / 10.8 h |"),
        "{measured}"
    );
    let summary = std::fs::read_to_string(results.join("gait_training/summary.md")).unwrap();
    assert!(
        summary.contains("`measured/comp_benchmark_ranges.md`"),
        "{summary}"
    );
    insta::assert_snapshot!("gait_training_quick_digests", digest_lines(&results));
    for name in ["train", "simu", "gait"] {
        for ext in ["svg", "png"] {
            let f = dir.join(format!("figures/gait_training/{name}.{ext}"));
            assert!(f.is_file(), "{} missing", f.display());
        }
    }

    // Post-training: the agent reports the halved rates, the 12-motor agent its 12 actions.
    let pt = stage_dir(
        &results,
        "train",
        "expert_steps = 5",
        Some("fresh_critics = true"),
    );
    let agent = std::fs::read_to_string(pt.join("agent.toml")).unwrap();
    assert!(agent.contains("lr_critic = 0.001"), "{agent}");
    assert!(agent.contains("lr_actor = 0.0005"), "{agent}");
    // The fresh-critics ablation is post-training too (same rates), from the same MBRL agent.
    let fresh = stage_dir(
        &results,
        "train",
        "fresh_critics = true",
        Some("keep_replay = true"),
    );
    let fresh_agent = std::fs::read_to_string(fresh.join("agent.toml")).unwrap();
    assert!(fresh_agent.contains("lr_critic = 0.001"), "{fresh_agent}");
    let from = |dir: &std::path::Path| {
        let m = std::fs::read_to_string(dir.join("manifest.toml")).unwrap();
        m.lines()
            .find(|l| l.starts_with("from = "))
            .map(str::to_string)
    };
    assert!(from(&pt).is_some());
    assert_eq!(from(&pt), from(&fresh));
    // [S]: post-training trains on the MBRL agent's replay (3 × 20 surrogate transitions) and
    // adds its own 2 × 20; the ablation starts from an empty replay.
    let replay_len = |dir: &std::path::Path| {
        let r = std::fs::read_to_string(dir.join("replay.toml")).unwrap();
        r.lines()
            .find(|l| l.starts_with("len = "))
            .map(str::to_string)
    };
    assert_eq!(replay_len(&pt).as_deref(), Some("len = 100"));
    assert_eq!(replay_len(&fresh).as_deref(), Some("len = 40"));
    // The second ablation keeps the MBRL replay with its new critics, from the same agent.
    let fresh_keep = stage_dir(
        &results,
        "train",
        "fresh_critics = true\nkeep_replay = true",
        None,
    );
    assert_eq!(from(&fresh_keep), from(&pt));
    assert_eq!(replay_len(&fresh_keep).as_deref(), Some("len = 100"));
    // Its history: surrogate steps of MBRL (3 episodes × 20), simulator steps of its own 2 × 20.
    let summary = csv_row(&pt.join("table.csv"), 0);
    assert_eq!(summary("model_steps"), "60.0");
    assert_eq!(summary("sim_steps"), "40.0");
    assert_eq!(summary("sim_seconds"), "2.0");

    // The evaluation of the post-trained agent: the expert trot drives its first 5 steps (the
    // trace's row k + 1 holds the action applied at step k), then the agent.
    let eval = std::fs::read_dir(results.join("cache/evaluate"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            let m = std::fs::read_to_string(p.join("manifest.toml")).unwrap();
            m.contains(&format!(
                "agent = \"{}\"",
                pt.file_name().unwrap().to_str().unwrap()
            ))
        })
        .expect("the evaluation of the post-trained agent");
    let trace = eval.join("trace.csv");
    for i in 0..4 {
        let a = column(&trace, &format!("a_{i}"));
        for k in 0..5 {
            let expert = expert_trot(k as f64 * 0.05, EXPERT_PERIOD_S).0[i];
            assert!((a[k + 1] - expert).abs() < 1e-12, "a_{i} step {k}");
        }
        // The rest action before the first step.
        assert_eq!(a[0], [0.5, 0.0, 0.5, 0.0][i]);
    }

    // Same bits in a fresh folder.
    let dir2 = scratch("gait_quick_again");
    let out = softq(&dir2, &args);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(digests(&results), digests(&dir2.join("results")));
}
