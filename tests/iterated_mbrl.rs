//! Iterated MBRL (issue 39 part 4), quick profile: each round's collection is the previous
//! round's policy on the simulator (its own sequences, the same bits on one thread or two),
//! each refit sees the base data and every round's sequences so far, and the rounds table
//! renders a row per round.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{scratch, softq, stderr};

/// stage name → (kind, hash, digest) from an experiment's `digests.csv`.
fn stages(results: &Path) -> BTreeMap<String, (String, String, String)> {
    let text = std::fs::read_to_string(results.join("iterated_mbrl/digests.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|line| {
            // stage,"point",kind,hash,digest,files_digest (the point is quoted, with commas).
            let (stage, rest) = line.split_once(',').unwrap();
            let after_point = rest.rsplitn(5, ',').collect::<Vec<_>>();
            let (digest, hash, kind) = (after_point[1], after_point[2], after_point[3]);
            (
                stage.to_string(),
                (kind.to_string(), hash.to_string(), digest.to_string()),
            )
        })
        .collect()
}

/// Column `name` of the CSV copy of table `file` of a stage's artifact.
fn column(results: &Path, stage: &(String, String, String), file: &str, name: &str) -> Vec<f64> {
    let path = results.join(format!("cache/{}/{}/{file}.csv", stage.0, stage.1));
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let c = header.iter().position(|h| *h == name).unwrap();
    lines
        .map(|l| l.split(',').nth(c).unwrap().parse().unwrap())
        .collect()
}

#[test]
fn quick_iterated_mbrl_collects_each_policy_and_refits_on_every_round() {
    let runs: Vec<_> = ["1", "2"]
        .iter()
        .map(|threads| {
            let dir = scratch(&format!("iterated_mbrl_quick_{threads}"));
            let args = [
                "run",
                "experiments/iterated_mbrl.toml",
                "--profile",
                "quick",
                "--threads",
                threads,
            ];
            let out = softq(&dir, &args);
            assert!(out.status.success(), "{}", stderr(&out));
            dir.join("results")
        })
        .collect();
    let (one, two) = (stages(&runs[0]), stages(&runs[1]));
    // The policy's sequences are the same bits whatever the thread count.
    for r in 1..=4 {
        let name = format!("data_r{r}");
        assert_eq!(one[&name], two[&name], "{name}");
    }
    let results = &runs[0];
    // Each refit: the 30 base sequences and 3 more per round so far.
    for r in 1..=4 {
        let fit = &one[&format!("fit_r{r}")];
        assert_eq!(
            column(results, fit, "summary", "sequences"),
            [30.0 + 3.0 * r as f64]
        );
    }
    // Agent-driven sequences: no expert among them, actions inside [0, 1], and each round's
    // policy acts differently from the one before (another agent, other actions).
    let mut first_actions = Vec::new();
    for r in 1..=4 {
        let data = &one[&format!("data_r{r}")];
        assert!(column(results, data, "sequences", "expert")
            .iter()
            .all(|&e| e == 0.0));
        let b1 = column(results, data, "table", "a_b1");
        assert!(b1.iter().all(|a| (0.0..=1.0).contains(a)), "{b1:?}");
        first_actions.push(b1);
    }
    for pair in first_actions.windows(2) {
        assert_ne!(pair[0], pair[1]);
    }
    let rounds = std::fs::read_to_string(results.join("iterated_mbrl/rounds.csv")).unwrap();
    let labels: Vec<&str> = rounds.lines().skip(1).collect();
    assert_eq!(labels.len(), 6, "{rounds}");
    assert!(labels[1].contains("round 0") && labels[5].contains("round 4"));
}
