//! The diagnosis of the gait agents (issue 22), quick profile: the fixed-controller probes
//! report eq. 12 term by term (their sum is the return), the rest action stands still and the
//! expert trot walks on the simulator; every post-training ablation and the batch study
//! render their rows.

mod common;

use common::{csv_column as column, scratch, softq, stderr};

/// Every row of the table at `path`: the `term_*` columns (eq. 12's terms) add up to `return`.
fn terms_add_up(path: &std::path::Path) {
    let ret = column(path, "return");
    let terms: Vec<Vec<f64>> = ["alive", "speed", "jerk", "band", "ma16", "lateral"]
        .iter()
        .map(|t| column(path, &format!("term_{t}")))
        .collect();
    for (row, r) in ret.iter().enumerate() {
        let sum: f64 = terms.iter().map(|t| t[row]).sum();
        assert!(
            (sum - r).abs() < 1e-9,
            "{} row {row}: {sum} vs {r}",
            path.display()
        );
    }
}

#[test]
fn quick_gait_diagnosis_probes_and_ablations() {
    let dir = scratch("diagnosis_quick");
    let args = [
        "run",
        "experiments/gait_diagnosis.toml",
        "--profile",
        "quick",
    ];
    let out = softq(&dir, &args);
    assert!(out.status.success(), "{}", stderr(&out));
    let results = dir.join("results/gait_diagnosis");
    for probe in ["probe_sim", "probe_sim_pt", "probe_dnn", "probe_lstm"] {
        let path = results.join(format!("{probe}.csv"));
        terms_add_up(&path);
        // The quick profile's amplitudes: the rest action, then the expert.
        assert_eq!(column(&path, "amplitude"), [0.0, 1.0], "{probe}");
    }
    let sim = results.join("probe_sim.csv");
    let speed = column(&sim, "speed_m_s");
    assert!(
        speed[0].abs() < 1e-3,
        "the rest action holds s0: {}",
        speed[0]
    );
    assert!(speed[1] > 0.03, "the expert trot walks: {}", speed[1]);
    // The rest action has no jerk and stays in the band: only the alive and speed terms.
    for t in ["jerk", "band", "ma16", "lateral"] {
        assert_eq!(column(&sim, &format!("term_{t}"))[0], 0.0, "{t}");
    }
    // The post-training reward subtracts v_y² on the simulator probe that uses it.
    let pt = results.join("probe_sim_pt.csv");
    assert!(column(&pt, "term_lateral")[1] < 0.0);
    let ablations = std::fs::read_to_string(results.join("post_training_ablations.md")).unwrap();
    for row in [
        "MBRL+PT, empty replay (the reading before [S] was read)",
        "MBRL's replay kept ([S]: gait_training's MBRL+PT)",
        "MBRL+PT, sampled actions",
        "α restarted at 1",
        "fresh critics",
        "fresh critics, MBRL's replay kept",
        "no expert prefix",
        "a new agent with post-training's settings (nothing inherited)",
        "MFRL (from scratch)",
    ] {
        assert!(
            ablations.contains(&format!("| {row} |")),
            "{row}: {ablations}"
        );
    }
    let batch = std::fs::read_to_string(results.join("mbrl_batch.md")).unwrap();
    assert!(batch.contains("| batch 4096 (paper) |"), "{batch}");
    // Every training stage's episodes: the terms' sums add up to the episode's return.
    let mut checked = 0;
    for e in std::fs::read_dir(dir.join("results/cache/train"))
        .unwrap()
        .flatten()
    {
        let path = e.path().join("episodes.csv");
        terms_add_up(&path);
        checked += 1;
    }
    // The quick profile gives the three MBRL batches one batch: one stage serves them.
    assert_eq!(
        checked, 18,
        "MBRL, post-training ×9, a new agent with its settings, MFRL, post-training and MFRL \
         with the servo travel cap, post-training and MFRL with the actor every update, and \
         MFRL at v_ref 0.3 at two batches"
    );
    // The transfer stage: the simulator's settled start is the collection's s0, so both
    // closed-loop runs and the one-step predictions start from the same state.
    let transfer = dir.join("results/cache/transfer");
    let runs: Vec<_> = std::fs::read_dir(&transfer).unwrap().flatten().collect();
    assert_eq!(
        runs.len(),
        2,
        "RL and collection gains (the quick batches are one agent)"
    );
    for e in runs {
        let trace = e.path().join("trace.csv");
        assert_eq!(column(&trace, "t_s").len(), 11, "s0 and 10 steps");
        for c in ["roll", "pitch", "vx", "f_fl", "f_rl"] {
            let sim = column(&trace, &format!("sim_{c}"));
            for run in ["surrogate", "open_loop", "one_step"] {
                assert_eq!(
                    column(&trace, &format!("{run}_{c}"))[0],
                    sim[0],
                    "{run} {c}"
                );
            }
        }
    }
    for name in [
        "probe",
        "terms_pt",
        "ablations",
        "mbrl_batch",
        "mfrl_batch",
        "transfer",
    ] {
        let f = dir.join(format!("figures/gait_diagnosis/{name}.png"));
        assert!(f.is_file(), "{} missing", f.display());
    }
}
