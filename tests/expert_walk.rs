//! The expert gait on the simulator, end to end (issue 3): metrics snapshot of the quick profile
//! beside the paper's expert row, exact digests of the 2 s trace, figures, bit-identical reruns.

mod common;

use common::{csv_row, digest_lines, digests, scratch, softq, stderr};

#[test]
fn quick_profile_metrics_snapshot_digest_and_figures() {
    let dir = scratch("expert_walk_quick");
    let out = softq(
        &dir,
        &["run", "experiments/expert_walk.toml", "--profile", "quick"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let md = std::fs::read_to_string(dir.join("results/expert_walk/benchmark_expert.md")).unwrap();
    insta::assert_snapshot!("expert_walk_quick_metrics", md);
    // The golden digest of the whole 2 s trace (every bit of every column), metrics and pictures.
    insta::assert_snapshot!(
        "expert_walk_quick_digests",
        digest_lines(&dir.join("results"))
    );
    for name in ["foot_trajectories", "forward_speed", "robot"] {
        for ext in ["svg", "png"] {
            let f = dir.join(format!("figures/expert_walk/{name}.{ext}"));
            assert!(f.is_file(), "{} missing", f.display());
        }
    }

    // The quick metrics, read back: the expert walks forward without failing.
    let ours = csv_row(&dir.join("results/expert_walk/benchmark_expert.csv"), 0);
    let get = |name: &str| -> f64 { ours(name).parse().unwrap() };
    assert_eq!(ours("source"), "softq");
    assert!((0.03..0.3).contains(&get("speed_m_s")));
    assert_eq!(get("failed"), 0.0);
    assert!((get("swing_period_s") - 0.8).abs() < 0.05);

    // A second run in a fresh folder gives the same bits.
    let dir2 = scratch("expert_walk_quick_again");
    let out = softq(
        &dir2,
        &["run", "experiments/expert_walk.toml", "--profile", "quick"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        digests(&dir.join("results")),
        digests(&dir2.join("results"))
    );
}
