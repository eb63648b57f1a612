//! The report a reviewer reads (issue 13): the claims table of the quick profile, its
//! bit-identity across renders, `softq diff` and `reproduce --check` against a reference.

mod common;

use std::path::Path;

use common::{command_from, repo, scratch, softq, stderr, stdout};

/// REPORT.md's claims section: from `## Claims` to the experiments table.
fn claims_section(report: &str) -> String {
    let start = report.find("## Claims").expect("a claims section");
    let end = report
        .find("## Experiments")
        .expect("an experiments section");
    report[start..end].trim().to_string()
}

/// Every rendered CSV and Markdown file under `results/` (not the cache), with its bytes.
fn rendered(results: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for exp in std::fs::read_dir(results).unwrap().flatten() {
        if exp.file_name() == "cache" || !exp.path().is_dir() {
            continue;
        }
        // Files only: `measured/` holds wall-clock columns, which differ between runs.
        for f in std::fs::read_dir(exp.path()).unwrap().flatten() {
            if f.path().is_dir() {
                continue;
            }
            out.push((
                f.path().display().to_string(),
                std::fs::read(f.path()).unwrap(),
            ));
        }
    }
    out.push((
        "REPORT.md".into(),
        std::fs::read(results.join("REPORT.md")).unwrap(),
    ));
    out.sort();
    out
}

fn copy_tables(from: &Path, to: &Path) {
    for exp in std::fs::read_dir(from).unwrap().flatten() {
        if exp.file_name() == "cache" || !exp.path().is_dir() {
            continue;
        }
        let dest = to.join(exp.file_name());
        std::fs::create_dir_all(&dest).unwrap();
        for f in std::fs::read_dir(exp.path()).unwrap().flatten() {
            if f.path().is_file() {
                std::fs::copy(f.path(), dest.join(f.file_name())).unwrap();
            }
        }
    }
}

/// `reproduce --profile quick --check --reference <reference>` with results inside `dir`.
fn reproduce_quick_check(dir: &Path, reference: &str) -> std::process::Output {
    softq(
        dir,
        &[
            "reproduce",
            "--profile",
            "quick",
            "--check",
            "--reference",
            reference,
        ],
    )
}

#[test]
fn claims_are_decided_reproducibly_and_checked_against_a_reference() {
    let dir = scratch("report");
    let results = dir.join("results");
    let out = softq(&dir, &["reproduce", "--profile", "quick", "--jobs", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report = std::fs::read_to_string(results.join("REPORT.md")).unwrap();
    let claims = claims_section(&report);
    // Every experiment with claims shows up, every claim gets one of the four verdicts.
    for id in [
        "stable_from_200_to_2000",
        "dnn_beats_lstm_at_1s",
        "expert_speed",
        "pt_faster_than_mfrl",
        "mbrl_return_180",
        "sac_solves_point_mass",
        "inverse_kinematics_exact",
    ] {
        assert!(
            claims.contains(&format!("`{id}`")),
            "{id} missing:\n{claims}"
        );
    }
    assert!(claims.contains("**not comparable**: eq. 12"), "{claims}");
    insta::assert_snapshot!("report_quick_claims", claims);

    // A second render from the cache is bit-identical (bootstrap streams seeded from the spec).
    let before = rendered(&results);
    let out = softq(&dir, &["report", "--profile", "quick"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(before == rendered(&results), "a second render differs");

    // Without the cache (a fresh clone, another machine), REPORT.md is assembled from what
    // the renders committed: the same claims, each section marked as committed.
    let fresh = dir.join("fresh");
    let clone = fresh.join("results");
    copy_tables(&results, &clone);
    let clone_arg = clone.to_str().unwrap();
    let out = softq(&fresh, &["report", "--profile", "quick"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let assembled = std::fs::read_to_string(clone.join("REPORT.md")).unwrap();
    assert_eq!(
        claims_section(&assembled),
        claims,
        "claims from the committed files"
    );
    let experiments = std::fs::read_dir(repo().join("experiments"))
        .unwrap()
        .count();
    assert_eq!(
        assembled
            .matches("*As committed by an earlier render (its stages are not in this cache; their hashes match this spec).*")
            .count(),
        experiments,
        "{assembled}"
    );
    // Its tables are the committed files, untouched.
    for (path, bytes) in rendered(&results)
        .into_iter()
        .filter(|(p, _)| p.ends_with(".md"))
    {
        let twin = path.replace(results.to_str().unwrap(), clone_arg);
        if twin != path && !path.ends_with("REPORT.md") {
            assert!(std::fs::read(&twin).unwrap() == bytes, "{twin} changed");
        }
    }
    // One experiment rerun alone: REPORT.md still covers them all, that one rendered anew.
    let out = softq(
        &fresh,
        &[
            "reproduce",
            "--profile",
            "quick",
            "--experiment",
            "expert_gait",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let assembled = std::fs::read_to_string(clone.join("REPORT.md")).unwrap();
    assert_eq!(claims_section(&assembled), claims);
    assert_eq!(
        assembled
            .matches("*As committed by an earlier render")
            .count(),
        experiments - 1,
        "{assembled}"
    );
    assert!(assembled.contains(
        "| `expert_gait` | Fig. expert | `quick` | [summary](expert_gait/summary.md) (stage hashes"
    ));
    // A claims.csv that lost a claim no longer matches its summary: an error naming both.
    let csv = clone.join("expert_walk/claims.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| !l.starts_with("expert_speed,"))
        .collect();
    assert!(kept.len() < text.lines().count());
    std::fs::write(&csv, kept.join("\n") + "\n").unwrap();
    let out = softq(&fresh, &["report", "--profile", "quick"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("expert_walk/summary.md")
            && err.contains("claim `expert_speed` has no verdict in")
            && err.contains("expert_walk/claims.csv"),
        "{err}"
    );

    // The run against a copy of itself: nothing differs, --check passes.
    let reference = dir.join("reference");
    copy_tables(&results, &reference);
    let reference_arg = reference.to_str().unwrap();
    let out = softq(&dir, &["diff", reference_arg]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains(" 0 differ."), "{text}");
    assert!(text.contains("0 verdict(s) changed"), "{text}");
    assert!(text.contains("Every table cell identical."), "{text}");
    // The copy has no wall-clock tables (they are never committed): not compared.
    assert!(text.contains("## Measurements\n\nNot compared"), "{text}");

    // With them, a changed wall time is reported apart and is no difference.
    let timed = dir.join("reference_timed");
    copy_tables(&results, &timed);
    let measured = results.join("gait_training/measured");
    std::fs::create_dir_all(timed.join("gait_training/measured")).unwrap();
    for f in std::fs::read_dir(&measured).unwrap().flatten() {
        std::fs::copy(
            f.path(),
            timed.join("gait_training/measured").join(f.file_name()),
        )
        .unwrap();
    }
    let csv = timed.join("gait_training/measured/comp_benchmark_ranges.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[1] = lines[1].replacen("MBRL+PT,softq,", "MBRL+PT,softq,x", 1);
    std::fs::write(&csv, lines.join("\n") + "\n").unwrap();
    let out = softq(&dir, &["diff", timed.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    let section = &text[text.find("## Measurements").expect("section")..];
    assert!(
        section.contains("`gait_training/measured/comp_benchmark_ranges.csv`: 1 cell(s) changed"),
        "{text}"
    );
    assert!(
        text.contains(" 0 differ.") && text.contains("0 verdict(s) changed"),
        "{text}"
    );
    let out = reproduce_quick_check(&dir, reference_arg);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("identical to the reference"));

    // The default reference is the results folder as committed (`git:HEAD`).
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .current_dir(&dir)
            .args(["-c", "user.name=softq", "-c", "user.email=softq@localhost"])
            .args(args)
            .output()
    };
    if git(&["init", "-q"]).is_ok_and(|o| o.status.success()) {
        std::fs::write(dir.join(".gitignore"), "results/cache/\n").unwrap();
        assert!(git(&["add", "results", ".gitignore"])
            .unwrap()
            .status
            .success());
        assert!(git(&["commit", "-qm", "reference"])
            .unwrap()
            .status
            .success());
        let out = softq(&dir, &["diff"]);
        assert!(out.status.success(), "{}", stderr(&out));
        let text = stdout(&out);
        assert!(
            text.contains("at git `HEAD`") && text.contains(" 0 differ."),
            "{text}"
        );
        // A results folder outside the repository (a long run under /var/tmp) is compared
        // with the repository's ./results as committed: run from the repository's root.
        let outside = scratch("report-outside");
        copy_tables(&results, &outside.join("results"));
        let out = command_from(&dir)
            .arg("--results")
            .arg(outside.join("results"))
            .arg("diff")
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        let text = stdout(&out);
        assert!(
            text.contains("`results` at git `HEAD`") && text.contains(" 0 differ."),
            "{text}"
        );
        let _ = std::fs::remove_dir_all(&outside);
        // A results folder inside the repository that does not exist yet: reproduce --check
        // makes it and compares it with its committed self.
        // (run from the scratch repository: its specs' robot paths lead to the real robots)
        let kept = dir.join("results-kept");
        std::fs::rename(&results, &kept).unwrap();
        std::os::unix::fs::symlink(repo().join("robots"), dir.join("robots")).unwrap();
        let out = command_from(&dir)
            .arg("--experiments")
            .arg(repo().join("experiments"))
            .args(["--figures", "figures", "reproduce", "--profile", "quick"])
            .args(["--experiment", "expert_walk", "--check"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(
            stdout(&out).contains("identical to the reference"),
            "{}",
            stdout(&out)
        );
        std::fs::remove_dir_all(&results).unwrap();
        std::fs::rename(&kept, &results).unwrap();
    } else {
        eprintln!("git is not available: the git:HEAD reference is not tested here");
    }

    // One spec value changed in a scratch copy of the experiments: the walk's stage differs,
    // its tables change, and --check fails with exit code 1.
    let experiments = dir.join("experiments");
    std::fs::create_dir_all(&experiments).unwrap();
    for f in std::fs::read_dir(repo().join("experiments"))
        .unwrap()
        .flatten()
    {
        std::fs::copy(f.path(), experiments.join(f.file_name())).unwrap();
    }
    let walk = experiments.join("expert_walk.toml");
    let text = std::fs::read_to_string(&walk).unwrap();
    let changed = text.replace(
        "\"stage.walk.duration\" = 2.0",
        "\"stage.walk.duration\" = 1.5",
    );
    assert_ne!(changed, text);
    std::fs::write(&walk, changed).unwrap();
    let exp_arg = experiments.to_str().unwrap();
    let out = softq(
        &dir,
        &[
            "--experiments",
            exp_arg,
            "reproduce",
            "--profile",
            "quick",
            "--check",
            "--reference",
            reference_arg,
        ],
    );
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains("| expert_walk | walk |") && text.contains("different config"),
        "{text}"
    );
    assert!(
        text.contains("`expert_walk/benchmark_expert.csv`"),
        "{text}"
    );
    assert!(
        stderr(&out).contains("reproduce --check"),
        "{}",
        stderr(&out)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `reproduce --check` with a reference it cannot read says so before any stage runs (exit 2,
/// nothing computed), not after the run.
#[test]
fn an_unreadable_reference_stops_reproduce_check_before_it_runs() {
    let dir = scratch("check-reference");
    let out = reproduce_quick_check(&dir, "git:no-such-revision");
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("no-such-revision"),
        "{}",
        stderr(&out)
    );
    assert!(
        !dir.join("results/cache").exists(),
        "a stage ran before the reference was read"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
