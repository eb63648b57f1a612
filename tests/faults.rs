//! Nothing lost under faults (issue 14): the quick profile of every experiment, killed at many
//! points — by SIGKILL once a seeded number of stages have been computed and by an abort at
//! seeded random fault points inside artifact writes and commits — and resumed each time, ends
//! with the digests of an uninterrupted run and no temporary files left behind.

mod common;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

use common::{command, digests, run_spec, scratch};

fn reproduce(dir: &Path, fault_at: Option<usize>) -> Command {
    let mut cmd = command(dir);
    cmd.args(["reproduce", "--profile", "quick", "--jobs", "2"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if let Some(k) = fault_at {
        cmd.env("SOFTQ_FAULT_AT", k.to_string());
    }
    cmd
}

/// Temporary files or folders anywhere under `dir` (`.tmp-<hash>` stage folders, `.ckpt-<hash>`
/// checkpoints of committed stages, `*.tmp`).
fn strays(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    fn walk(d: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(d).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            let temporary = name.starts_with(".tmp-") || name.starts_with(".ckpt-");
            if temporary || name.ends_with(".tmp") || name.contains(".tmp.") {
                out.push(e.path().display().to_string());
            }
            if e.path().is_dir() {
                walk(&e.path(), out);
            }
        }
    }
    walk(dir, &mut out);
    out
}

/// A small xorshift generator: the kill points are seeded, so a failure can be replayed.
struct Rng(u64);
impl Rng {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0 % n.max(1)
    }
}

#[test]
fn killed_anywhere_the_run_resumes_to_the_same_bits() {
    // The uninterrupted run: its digests, its wall time and how many fault points it passes.
    let reference = scratch("faults-reference");
    let out = reproduce(&reference, Some(0)).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    let computed = err.lines().filter(|l| l.contains(" computed ")).count();
    assert!(out.status.success(), "{err}");
    let points: usize = err
        .lines()
        .find_map(|l| l.strip_prefix("fault points passed: "))
        .expect("the count of fault points")
        .parse()
        .unwrap();
    let want = digests(&reference.join("results"));
    assert!(
        want.len() >= 10 && points >= 50 && computed >= 10,
        "{} stages, {points} points, {computed} computed",
        want.len()
    );

    let dir = scratch("faults");
    let mut rng = Rng(0x5eed_2026_1215);
    let (mut kills, mut aborts, mut runs, mut rounds) = (0, 0, 0, 0);
    while kills + aborts < 20 {
        // One event: an abort at a random fault point, or SIGKILL at a random moment.
        runs += 1;
        let finished = if rng.below(2) == 0 {
            let k = 1 + rng.below(points as u64) as usize;
            let out = reproduce(&dir, Some(k)).output().unwrap();
            if !out.status.success() {
                aborts += 1;
            }
            out.status.success()
        } else {
            // SIGKILL once this run has computed the n-th stage, n within the first half of a
            // full run's stages: an event of the run, not a moment of the clock, so a failing
            // round replays (up to where the other job stands).
            let n = 1 + rng.below(computed as u64 / 2) as usize;
            let mut child = reproduce(&dir, None).spawn().unwrap();
            let stderr = BufReader::new(child.stderr.take().unwrap());
            let mut seen = 0;
            let mut killed = false;
            for line in stderr.lines() {
                seen += usize::from(line.unwrap().contains(" computed "));
                if seen == n {
                    child.kill().unwrap(); // SIGKILL
                    killed = true;
                    break;
                }
            }
            let status = child.wait().unwrap();
            kills += usize::from(killed);
            !killed && status.success()
        };
        if finished {
            // A round ended in a complete run: it must equal the reference; start over.
            assert_eq!(digests(&dir.join("results")), want, "round {rounds}");
            assert!(strays(&dir).is_empty(), "{:?}", strays(&dir));
            rounds += 1;
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
        }
    }
    // Resume the last round to the end.
    runs += 1;
    let out = reproduce(&dir, None).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(digests(&dir.join("results")), want);
    assert!(strays(&dir).is_empty(), "{:?}", strays(&dir));
    eprintln!(
        "{kills} SIGKILLs and {aborts} aborts at fault points ({points} points per run), \
         {runs} runs, {rounds} rounds completed before the last; digests equal"
    );
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&reference);
}

const COLLECT: &str = r#"
[experiment]
name = "collect_fixture"
title = "A collection long enough for checkpoint blocks"
reproduces = ["checkpoint mechanics"]

[stage.data]
kind = "collect"
robot = "robots/softq.toml"
sequences = 250
steps = 4
expert_fraction = 0.02
hold = [2, 10]
data_seed = 0

[[table]]
name = "sequences"
stage = "data"
file = "sequences"
"#;

fn run_collect(dir: &Path, every: &str, fault: Option<usize>) -> std::process::Output {
    run_spec(dir, "collect.toml", COLLECT, every, fault)
}

/// A collection killed inside its blocks of 100 sequences resumes from the blocks it saved and
/// ends with the bits of an uninterrupted collection.
#[test]
fn a_killed_collection_resumes_from_its_blocks() {
    let plain = scratch("collect-plain");
    let out = run_collect(&plain, "0", Some(0));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want = digests(&plain.join("results"));
    let with = scratch("collect-with");
    let out = run_collect(&with, "1", Some(0));
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{err}");
    assert_eq!(digests(&with.join("results")), want);
    // Each block passes four fault points (its Parquet, its CSV, its marker, the swap into
    // place): the sixth is inside the second block, after the first was saved.
    let dir = scratch("collect-killed");
    let out = run_collect(&dir, "1", Some(6));
    assert!(!out.status.success(), "the kill did not happen");
    let out = run_collect(&dir, "1", None);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{err}");
    assert!(err.contains("resumed 100 of 250 sequences"), "{err}");
    assert_eq!(digests(&dir.join("results")), want);
    assert!(strays(&dir).is_empty(), "{:?}", strays(&dir));
}

/// The collection above, then an LSTM fit of 6 epochs (dropout: a second random stream).
fn fit_spec() -> String {
    COLLECT.replace(
        "[[table]]",
        "[stage.fit]\nkind = \"fit\"\nfrom = \"data\"\narch = { kind = \"lstm\" }\nsequences = 40\nfit = { epochs = 6, batch = 64, lr = 1e-3, holdout = 0.15 }\n\n[[table]]",
    )
}

/// A fit killed after some epochs resumes from its checkpoint (every 2 epochs here) and ends
/// with the bits of an uninterrupted fit.
#[test]
fn a_killed_fit_resumes_from_its_epoch_checkpoint() {
    let spec = fit_spec();
    let run = |dir: &Path, every: &str, fault: Option<usize>| {
        run_spec(dir, "fit.toml", &spec, every, fault)
    };
    let plain = scratch("fit-plain");
    let out = run(&plain, "0", None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want = digests(&plain.join("results"));
    // Checkpoints on, uninterrupted: the same bits.
    let with = scratch("fit-with");
    let out = run(&with, "2", None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(digests(&with.join("results")), want);
    // The collection cached first, so that the fault points counted are the fit's: abort at
    // the k-th of them for k = 1, 2, ... until a kill falls after a saved checkpoint.
    let dir = scratch("fit-killed");
    let out = run_collect(&dir, "0", None);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut resumed_at = None;
    for k in 1..40 {
        let _ = std::fs::remove_dir_all(dir.join("results/cache/fit"));
        let out = run(&dir, "2", Some(k));
        if out.status.success() {
            break;
        }
        let out = run(&dir, "2", None);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "{err}");
        assert_eq!(digests(&dir.join("results")), want, "killed at point {k}");
        if let Some(at) = err.lines().find_map(|l| l.split(" after epoch ").nth(1)) {
            resumed_at = Some(at.to_string());
            break;
        }
    }
    let at = resumed_at.expect("some kill fell after a fit checkpoint");
    assert!(at.starts_with("2 of 6") || at.starts_with("4 of 6"), "{at}");
}
