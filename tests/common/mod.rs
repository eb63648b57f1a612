//! Helpers shared by the integration tests: a scratch folder per test and the softq binary.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root (tests run the binary from here, so `robots/...` paths resolve).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh, empty scratch folder named after the test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softq-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `softq` run from `cwd`, arguments to add (results and figures default to folders there).
pub fn command_from(cwd: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_softq"));
    cmd.current_dir(cwd).env_remove("RUST_BACKTRACE");
    cmd
}

/// `softq` from the repository root with results and figures inside `dir`, arguments to add.
pub fn command(dir: &Path) -> Command {
    let mut cmd = command_from(&repo());
    cmd.arg("--results")
        .arg(dir.join("results"))
        .arg("--figures")
        .arg(dir.join("figures"));
    cmd
}

/// Runs `softq` from the repository root with results and figures inside `dir`.
pub fn softq(dir: &Path, args: &[&str]) -> Output {
    command(dir)
        .args(args)
        .output()
        .expect("the softq binary runs")
}

/// `softq run` of spec `text` (written to `dir/<file>`) with a checkpoint cadence and
/// optionally an abort at the k-th fault point (`SOFTQ_FAULT_AT`).
pub fn run_spec(dir: &Path, file: &str, text: &str, every: &str, fault: Option<usize>) -> Output {
    let spec = dir.join(file);
    std::fs::write(&spec, text).unwrap();
    let mut cmd = command(dir);
    cmd.args(["run", spec.to_str().unwrap(), "--checkpoint-every", every]);
    if let Some(k) = fault {
        cmd.env("SOFTQ_FAULT_AT", k.to_string());
    }
    cmd.output().expect("the softq binary runs")
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// `(kind, hash, digest)` of every committed artifact under `results/cache`, sorted by kind
/// and hash.
pub fn artifacts(results: &Path) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    let cache = results.join("cache");
    let Ok(kinds) = std::fs::read_dir(&cache) else {
        return out;
    };
    for kind in kinds.flatten().filter(|k| k.path().is_dir()) {
        for stage in std::fs::read_dir(kind.path()).unwrap().flatten() {
            // `.tmp-*` staging folders (a killed run may leave one half-written) and `.ckpt-*`
            // checkpoints are not committed artifacts.
            if stage.file_name().to_string_lossy().starts_with('.') {
                continue;
            }
            let manifest = stage.path().join("manifest.toml");
            if let Ok(text) = std::fs::read_to_string(&manifest) {
                let m: toml::Value = toml::from_str(&text).unwrap();
                let field = |k: &str| m[k].as_str().unwrap().to_string();
                out.push((field("kind"), field("hash"), field("digest")));
            }
        }
    }
    out.sort();
    out
}

/// `(hash, digest)` of every committed artifact under `results/cache`, sorted.
pub fn digests(results: &Path) -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = artifacts(results)
        .into_iter()
        .map(|(_, hash, digest)| (hash, digest))
        .collect();
    out.sort();
    out
}

/// Every file under `dir` with its bytes, sorted by path (for "nothing changed" checks).
pub fn snapshot_tree(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    fn walk(d: &Path, out: &mut Vec<(PathBuf, Vec<u8>)>) {
        let Ok(entries) = std::fs::read_dir(d) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.file_name().is_some_and(|n| n != ".lock") {
                out.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    walk(dir, &mut out);
    out.sort();
    out
}

/// The digests as snapshot text, one artifact per line: its kind, the stages that reached it
/// (`experiment/stage` and the grid point, from each experiment's `digests.csv`; a stage
/// shared by several is listed once per use), its hash prefix and its digest; sorted.
pub fn digest_lines(results: &Path) -> String {
    let mut names: std::collections::BTreeMap<String, Vec<String>> = Default::default();
    for exp in std::fs::read_dir(results).unwrap().flatten() {
        let Ok(text) = std::fs::read_to_string(exp.path().join("digests.csv")) else {
            continue;
        };
        let experiment = exp.file_name().to_string_lossy().to_string();
        for row in softq::report::diff::parse_csv(&text).iter().skip(1) {
            let (stage, point, hash) = (&row[0], &row[1], &row[3]);
            let at = if point.is_empty() {
                String::new()
            } else {
                format!(" {point}")
            };
            names
                .entry(hash.clone())
                .or_default()
                .push(format!("{experiment}/{stage}{at}"));
        }
    }
    let mut lines: Vec<String> = artifacts(results)
        .iter()
        .map(|(kind, hash, digest)| {
            let who = names
                .get(hash)
                .map_or("(in no experiment's digests)".into(), |v| v.join("; "));
            format!("{kind} {who} {} {digest}", &hash[..12])
        })
        .collect();
    lines.sort();
    lines.join("\n")
}

/// Row `row` (0 = first data row) of a CSV written by softq, as a lookup by column name.
pub fn csv_row(path: &Path, row: usize) -> impl Fn(&str) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let values: Vec<String> = lines
        .nth(row)
        .unwrap()
        .split(',')
        .map(String::from)
        .collect();
    move |name: &str| {
        let i = header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name}"));
        values[i].clone()
    }
}

/// Column `name` of a CSV file, as numbers (empty cells, e.g. a missing sample, as NaN).
pub fn csv_column(path: &Path, name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let i = header
        .iter()
        .position(|h| *h == name)
        .unwrap_or_else(|| panic!("{}: no column {name}", path.display()));
    lines
        .map(|l| l.split(',').nth(i).unwrap().parse().unwrap_or(f64::NAN))
        .collect()
}
