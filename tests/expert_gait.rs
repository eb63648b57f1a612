//! The expert-gait experiment end to end: table values, snapshot and exact digest of the quick
//! profile, determinism across runs, `--jobs` and interruption (issue 2).

mod common;

use common::{digest_lines, digests, scratch, softq, stderr, stdout};

#[test]
fn quick_profile_table_snapshot_and_digest() {
    let dir = scratch("expert_quick");
    let out = softq(
        &dir,
        &["run", "experiments/expert_gait.toml", "--profile", "quick"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let md = std::fs::read_to_string(dir.join("results/expert_gait/expert_gait.md")).unwrap();
    insta::assert_snapshot!("expert_gait_quick_table", md);
    let check =
        std::fs::read_to_string(dir.join("results/expert_gait/inverse_kinematics_check.md"))
            .unwrap();
    insta::assert_snapshot!("expert_gait_quick_inverse", check);
    // Exact bits: the digests of both artifacts (rounded tables above can hide a last-bit change).
    insta::assert_snapshot!(
        "expert_gait_quick_digests",
        digest_lines(&dir.join("results"))
    );
    for name in ["expert_gait.svg", "expert_gait.png"] {
        assert!(
            dir.join("figures/expert_gait").join(name).is_file(),
            "{name} missing"
        );
    }
    let svg = std::fs::read_to_string(dir.join("figures/expert_gait/expert_gait.svg")).unwrap();
    assert!(
        svg.contains("time t (s)") && svg.contains("compression z_l (mm)"),
        "axis labels with units"
    );
    // plotters draws a dashed series as one short polyline per dash: this figure has 119
    // polylines with every series solid and 756 with the FR+RL series dashed.
    let polylines = svg.matches("<polyline").count();
    assert!(
        polylines > 300,
        "dashed series drawn ({polylines} polylines)"
    );
}

#[test]
fn table_follows_the_gait_the_mapping_and_eq2() {
    let dir = scratch("expert_values");
    let out = softq(&dir, &["run", "experiments/expert_gait.toml"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let csv = std::fs::read_to_string(dir.join("results/expert_gait/expert_gait.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    // Two periods of 0.8 s at T_s = 0.05 s, both ends included.
    assert_eq!(rows.len(), 33);
    let r = &rows[4]; // t = 0.2 s: pair 1 fully forward and compressed, pair 2 fully back.
    assert!((r[col("t_s")] - 0.2).abs() < 1e-12);
    assert!((r[col("alpha_b1_rad")] - std::f64::consts::PI / 5.0).abs() < 1e-12);
    assert!((r[col("z_l1_mm")] - 8.0).abs() < 1e-12);
    assert!((r[col("alpha_b2_rad")] + std::f64::consts::PI / 5.0).abs() < 1e-12);
    // eq. 2 with R_d = 17 mm and the 1.158 correction [S]: d_A = 17·1.158·π/5 + 8 mm.
    let d_a = 17.0 * 1.158 * std::f64::consts::PI / 5.0 + 8.0;
    assert!(
        (r[col("d_a_fl_mm")] - d_a).abs() < 1e-9,
        "{}",
        r[col("d_a_fl_mm")]
    );
    assert!((r[col("d_b_fl_mm")] - (8.0 - (d_a - 8.0) / 2.0)).abs() < 1e-9);
    // Diagonal legs move identically.
    for row in &rows {
        for t in ["a", "b", "c"] {
            assert_eq!(
                row[col(&format!("d_{t}_fl_mm"))],
                row[col(&format!("d_{t}_rr_mm"))]
            );
            assert_eq!(
                row[col(&format!("d_{t}_fr_mm"))],
                row[col(&format!("d_{t}_rl_mm"))]
            );
        }
    }
}

#[test]
fn second_run_is_all_cached_and_identical() {
    let dir = scratch("expert_cached");
    let first = softq(&dir, &["run", "experiments/expert_gait.toml"]);
    assert!(first.status.success(), "{}", stderr(&first));
    let d1 = digests(&dir.join("results"));
    let second = softq(&dir, &["run", "experiments/expert_gait.toml"]);
    assert!(
        stdout(&second).contains("2 stage(s): 0 computed, 2 cached"),
        "{}",
        stdout(&second)
    );
    assert_eq!(d1, digests(&dir.join("results")));
    let plan = softq(&dir, &["plan", "experiments/expert_gait.toml"]);
    assert!(
        stdout(&plan).contains("0 to run, 2 cached"),
        "{}",
        stdout(&plan)
    );
}

#[test]
fn list_and_check_know_the_experiment() {
    let dir = scratch("expert_list");
    let out = softq(&dir, &["list"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("expert_gait") && stdout(&out).contains("Fig. expert"),
        "{}",
        stdout(&out)
    );
    let out = softq(
        &dir,
        &[
            "check",
            "experiments/expert_gait.toml",
            "--profile",
            "quick",
        ],
    );
    assert!(
        stdout(&out)
            .contains("1 grid point(s), 2 stage instance(s) in profile quick; all profiles valid"),
        "{}",
        stdout(&out)
    );
}
