//! `softq verify` (issue 40): a seeded sample of a reference run's stages recomputed in a fresh
//! folder, their digests compared with the reference's `digests.csv` — identical for an honest
//! reference, exit code 1 naming the stage for a tampered one; a tighter budget samples fewer
//! stages, the same seed the same ones.

mod common;

use common::{scratch, softq, stderr, stdout};

/// The line of `text` that contains `what`.
fn line<'a>(text: &'a str, what: &str) -> &'a str {
    text.lines()
        .find(|l| l.contains(what))
        .unwrap_or_else(|| panic!("no line with `{what}` in {text}"))
}

#[test]
fn verify_recomputes_a_sample_and_catches_a_tampered_digest() {
    let dir = scratch("verify");
    let out = softq(
        &dir,
        &["run", "experiments/expert_walk.toml", "--profile", "quick"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let results = dir.join("results");
    // The reference: the expert walk's rendered results only (its digests.csv).
    let reference = dir.join("reference");
    std::fs::create_dir_all(reference.join("expert_walk")).unwrap();
    let digests = std::fs::read_to_string(results.join("expert_walk/digests.csv")).unwrap();
    std::fs::write(reference.join("expert_walk/digests.csv"), &digests).unwrap();
    let n = digests.lines().skip(1).count();
    assert!(n >= 2, "{digests}");
    let verify = |budget: &str, into: &str, reference: &std::path::Path| {
        softq(
            &dir,
            &[
                "verify",
                "--profile",
                "quick",
                "--budget",
                budget,
                "--reference",
                reference.to_str().unwrap(),
                "--into",
                dir.join(into).to_str().unwrap(),
            ],
        )
    };
    let out = verify("10m", "v1", &reference);
    assert!(out.status.success(), "{}{}", stdout(&out), stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains(&format!("{n} of {n} stages recomputed, all identical")),
        "{text}"
    );
    // A fresh folder is required: verify trusts no cache.
    let again = verify("10m", "v1", &reference);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(stderr(&again).contains("holds a cache already"));
    // A tampered digest: exit 1, the stage named.
    let tampered = dir.join("tampered");
    std::fs::create_dir_all(tampered.join("expert_walk")).unwrap();
    let mut lines: Vec<String> = digests.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[1].split(',').map(String::from).collect();
    // Columns …, hash, digest (of the data), files_digest: the data digest is what counts.
    let at = cells.len() - 2;
    let hash = cells[at - 1].clone();
    cells[at] = "0".repeat(64);
    lines[1] = cells.join(",");
    std::fs::write(
        tampered.join("expert_walk/digests.csv"),
        lines.join("\n") + "\n",
    )
    .unwrap();
    let out = verify("10m", "v2", &tampered);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        line(&stdout(&out), "differs:").contains(&hash[..12]),
        "{}",
        stdout(&out)
    );
    assert!(stderr(&out).contains("1 of"), "{}", stderr(&out));
    // A budget of a millisecond samples nothing it cannot afford, and says so.
    let out = verify("0.001s", "v3", &reference);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains(&format!("0 of {n} recorded stages sampled")),
        "{}",
        stdout(&out)
    );
}
