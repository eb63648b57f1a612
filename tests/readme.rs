//! The README and docs stay true (issue 40): the README's verdict block is what the committed
//! `results/` decide (`SOFTQ_UPDATE_README=1` rewrites it from them), and every `softq …` command line shown in the README and `docs/` parses
//! with the CLI it documents.

use std::path::{Path, PathBuf};

use clap::Parser;
use softq::cli::Cli;
use softq::report::readme;
use softq::spec::{self, Profile};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn the_readme_verdicts_are_the_committed_results() {
    std::env::set_current_dir(root()).unwrap();
    let mut files: Vec<PathBuf> = std::fs::read_dir("experiments")
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    let experiments: Vec<_> = files
        .iter()
        .map(|f| spec::load(f, Profile::Standard, &[]).unwrap())
        .collect();
    let want = readme::summary(&experiments, Path::new("results")).unwrap();
    let text = std::fs::read_to_string("README.md").unwrap();
    // `softq report` rewrites the block after a render; without the artifact cache,
    // SOFTQ_UPDATE_README=1 writes it from the committed results.
    if std::env::var("SOFTQ_UPDATE_README").as_deref() == Ok("1") {
        let new = readme::with_block(&text, &want).expect("README.md has the markers");
        std::fs::write("README.md", new).unwrap();
        return;
    }
    let have = readme::block(&text).expect("README.md has the verdict block's markers");
    assert_eq!(
        have, want,
        "README.md's verdicts are out of date: `softq report` rewrites them"
    );
    assert!(want.contains("claims of the paper"), "{want}");
}

/// Sample values for the placeholders of the docs' command synopses.
fn expand(line: &str) -> String {
    let mut words = Vec::new();
    for w in line.split_whitespace() {
        let w = w.trim_start_matches('[').trim_end_matches(']');
        let w = w.trim_end_matches("...");
        let w = match w {
            "FILE" => "experiments/expert_gait.toml",
            "HASH" => "0123456789ab",
            "N" | "J" | "S" | "K" => "2",
            "P" => "quick",
            "K=V" | "KEY=VALUE" => "stage.gait.periods=1",
            "DIR" => "results",
            "RUN" | "RUN_A" | "RUN_B" => "git:HEAD",
            w => w,
        };
        if !w.is_empty() {
            words.push(w.to_string());
        }
    }
    words.join(" ")
}

/// The `softq …` command lines of a Markdown text: whole lines in code blocks (a synopsis's
/// description column and a shell comment cut off), and inline code spans (`true` when inline:
/// a span may name a command without its required arguments).
fn command_lines(text: &str) -> Vec<(String, bool)> {
    let mut out = Vec::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            let l = line.trim_start().trim_start_matches("$ ");
            let l = l.strip_prefix("cargo run --release -- ").map_or_else(
                || l.strip_prefix("softq ").map(|r| r.to_string()),
                |r| Some(r.to_string()),
            );
            if let Some(rest) = l {
                let rest = rest.split("  ").next().unwrap(); // the synopsis's description
                let rest = rest.split(" #").next().unwrap().trim(); // a shell comment
                let rest = rest.split(" >").next().unwrap().trim(); // a redirection
                out.push((rest.to_string(), false));
            }
        } else {
            for (i, span) in line.split('`').enumerate() {
                if i % 2 == 1 {
                    if let Some(rest) = span.strip_prefix("softq ") {
                        out.push((rest.to_string(), true));
                    }
                }
            }
        }
    }
    out
}

#[test]
fn every_command_line_in_the_readme_and_docs_parses() {
    let mut files = vec![root().join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    files.extend(docs);
    let mut checked = 0;
    let mut bad = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for (line, inline) in command_lines(&text) {
            let expanded = expand(&line);
            let args = std::iter::once("softq".to_string())
                .chain(expanded.split_whitespace().map(String::from));
            checked += 1;
            match Cli::try_parse_from(args) {
                Ok(_) => {}
                Err(e) if inline && e.kind() == clap::error::ErrorKind::MissingRequiredArgument => {
                }
                Err(e) => bad.push(format!(
                    "{}: `softq {line}`: {}",
                    file.display(),
                    e.to_string().lines().next().unwrap_or_default()
                )),
            }
        }
    }
    assert!(checked >= 20, "only {checked} command lines found");
    assert!(bad.is_empty(), "stale command lines:\n{}", bad.join("\n"));
}
