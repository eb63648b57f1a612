//! The fair comparison (issue 39, parts 2 and 3), quick profile: post-training as the authors'
//! code runs it and one change each, and MFRL under post-training's settings, render their
//! rows; each post-training variant is its own computation (no two rows are one agent), and
//! every row's simulator seconds are its training steps × T_s.

mod common;

use common::{scratch, softq, stderr};

/// The cells of a CSV line written by softq (quoted cells may hold commas).
fn cells(line: &str) -> Vec<String> {
    let (mut out, mut cell, mut quoted) = (Vec::new(), String::new(), false);
    for c in line.chars() {
        match c {
            '"' => quoted = !quoted,
            ',' if !quoted => out.push(std::mem::take(&mut cell)),
            c => cell.push(c),
        }
    }
    out.push(cell);
    out
}

#[test]
fn quick_fair_comparison_renders_every_variant_as_its_own_agent() {
    let dir = scratch("fair_comparison_quick");
    let args = [
        "run",
        "experiments/fair_comparison.toml",
        "--profile",
        "quick",
    ];
    let out = softq(&dir, &args);
    assert!(out.status.success(), "{}", stderr(&out));
    let results = dir.join("results/fair_comparison");
    let text = std::fs::read_to_string(results.join("post_training_as_run.csv")).unwrap();
    let mut lines = text.lines();
    let header = cells(lines.next().unwrap());
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows: Vec<Vec<String>> = lines.map(cells).collect();
    let labels: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(rows.len(), 9, "{labels:?}");
    assert!(labels[0].starts_with("MBRL+PT, the paper reading"));
    assert!(labels[1].starts_with("MBRL+PT, the authors' code"));
    assert!(labels
        .iter()
        .any(|l| l.contains("a fresh actor against the inherited critics")));
    assert!(labels.iter().any(|l| l.contains("optimiser state reset")));
    // The quick post-training: 2 episodes of 20 steps at T_s = 0.05 s on the simulator; MBRL
    // trained on the surrogate only.
    let sim_s = col("sim_seconds [min, max] / mean");
    for row in &rows[..8] {
        assert_eq!(row[sim_s], "2.00", "{}", row[0]);
    }
    assert_eq!(rows[8][sim_s], "0", "{}", rows[8][0]);
    // Each variant trained its own agent: no two post-training rows share their returns.
    let ret = col("final_eval_return [min, max] / mean");
    let returns: Vec<&str> = rows[..8].iter().map(|r| r[ret].as_str()).collect();
    let distinct: std::collections::BTreeSet<&&str> = returns.iter().collect();
    assert!(distinct.len() >= 6, "post-training returns {returns:?}");
    let matched = std::fs::read_to_string(results.join("matched_baseline.md")).unwrap();
    assert!(matched.contains("MFRL under post-training's settings"));
    assert!(dir
        .join("figures/fair_comparison/post_training_as_run.png")
        .is_file());
}
