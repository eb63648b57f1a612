//! Sim-to-real (issue 15), quick profile: quick agents at v_ref 0.3 and the expert traverse
//! the nominal simulator and the physical stand-in (sensors, Kalman filter, every deviation and
//! each alone); tables and exact digests snapshotted, Fig. real_vx written, and the task's
//! rules read back from the traces.

mod common;

use common::{csv_column as column, digest_lines, scratch, softq, stderr};

#[test]
fn quick_sim_to_real_tables_digests_and_task_rules() {
    let dir = scratch("sim_to_real_quick");
    let out = softq(
        &dir,
        &["run", "experiments/sim_to_real.toml", "--profile", "quick"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let results = dir.join("results");
    let mut tables = String::new();
    for t in ["real_test", "gap_by_deviation", "expert_gap_by_deviation"] {
        let md = std::fs::read_to_string(results.join(format!("sim_to_real/{t}.md"))).unwrap();
        tables.push_str(&format!("{t}\n{md}\n\n"));
    }
    insta::assert_snapshot!("sim_to_real_quick_tables", tables);
    insta::assert_snapshot!("sim_to_real_quick_digests", digest_lines(&results));
    assert!(dir.join("figures/sim_to_real/real_vx.svg").exists());
    assert!(dir.join("figures/sim_to_real/real_vx.png").exists());

    // Every traverse trace: 2 s at most (the quick profile), the stop (phase 2) only after the
    // estimated distance reached 0.1 m, and on the physical stand-in with sensors a ToF column
    // with its dropouts (NaN) and finite samples.
    let mut with_tof = 0;
    for e in std::fs::read_dir(results.join("cache/traverse"))
        .unwrap()
        .flatten()
    {
        let trace = e.path().join("trace.csv");
        let t = column(&trace, "t_s");
        assert!(*t.last().unwrap() <= 2.0 + 1e-9, "{}", trace.display());
        let phase = column(&trace, "phase");
        let est = column(&trace, "wall_distance_est_m");
        if let Some(first) = phase.iter().position(|&p| p == 2.0) {
            assert!(est[first - 1] <= 0.1);
        }
        let tof = column(&trace, "tof_m");
        if tof.iter().any(|v| v.is_finite()) {
            with_tof += 1;
        }
    }
    // real_pt, real_pt_sampled, real_pt_fresh_keep, real_mfrl, real_m12, real_expert,
    // gap_sensors_only, expert_gap_sensors_only.
    assert_eq!(with_tof, 8);
}
