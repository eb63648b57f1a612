//! The module graph has no cycles: it is layered, and this test reads every `crate::…` path in
//! `src/` and fails when a module reaches into a layer above its own.
//!
//! 0. leaf: `error`, `rng`, `artifact` (tables, atomic writes, hashing, manifests), `input`
//!    (source positions, validated values) — import only each other;
//! 1. domain: `tensor`, `nn`, `gait`, `kinematics`, `robot`, `env`, `metrics`, `stats`,
//!    `sim`, `surrogate`, `rl` — import leaf and domain modules only;
//! 2. orchestration: `spec`, `plan`, `runner`, `stage`, `report`, `bench`, `cli` — anything.
//!
//! Run alone with `cargo test --release --test layers`.

use std::path::{Path, PathBuf};

const LEAF: &[&str] = &["error", "rng", "artifact", "input"];
const DOMAIN: &[&str] = &[
    "tensor",
    "nn",
    "gait",
    "kinematics",
    "robot",
    "env",
    "metrics",
    "stats",
    "real",
    "sim",
    "surrogate",
    "rl",
];
const ORCHESTRATION: &[&str] = &["spec", "plan", "runner", "stage", "report", "bench", "cli"];

/// The top-level module a file under `src/` belongs to (`src/sim/env.rs` → `sim`).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy();
    first.trim_end_matches(".rs").to_string()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Every top-level module named by a `crate::name` or `crate::{name, …}` path in `text`
/// (comments included: a doc link upwards is a dependency of the reader too).
fn crate_paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            for item in group[..end].split(',') {
                let name: String = item
                    .trim()
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                out.push(name);
            }
        } else {
            out.push(
                rest.chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect(),
            );
        }
    }
    out
}

fn layer(module: &str) -> Option<usize> {
    [LEAF, DOMAIN, ORCHESTRATION]
        .iter()
        .position(|l| l.contains(&module))
}

#[test]
fn no_module_imports_a_layer_above_its_own() {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut violations = Vec::new();
    for file in &files {
        let module = module_of(&src, file);
        if module == "lib" || module == "main" {
            continue;
        }
        let own = layer(&module).unwrap_or_else(|| {
            panic!("module `{module}` is in no layer: add it to tests/layers.rs")
        });
        let text = std::fs::read_to_string(file).unwrap();
        for used in crate_paths(&text) {
            // Re-exports at the crate root (`crate::Result`) belong to `error`.
            let used = match used.as_str() {
                "Error" | "InputError" | "Result" => "error".to_string(),
                _ => used,
            };
            if let Some(l) = layer(&used) {
                if l > own {
                    violations.push(format!(
                        "{}: `{module}` (layer {own}) uses `crate::{used}` (layer {l})",
                        file.strip_prefix(&src).unwrap().display()
                    ));
                }
            }
        }
    }
    violations.sort();
    violations.dedup();
    assert!(
        violations.is_empty(),
        "modules reaching into a higher layer:\n{}",
        violations.join("\n")
    );
}

#[test]
fn the_path_reader_sees_grouped_imports() {
    assert_eq!(
        crate_paths("use crate::{rng::Stream, stage};\nlet x = crate::plan::Plan::build;"),
        ["rng", "stage", "plan"]
    );
}
