//! The module graph has no cycles: it is layered, and this test reads every `crate::…` path in
//! `src/` and fails when a module reaches into a layer above its own; within a layer, neither
//! the top-level modules nor the sibling submodules of one module (`tensor::gemm` and
//! `tensor::pool`, read from `crate::…` and `super::…` paths) import each other in a cycle.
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

/// The module path of a file under `src/` (`src/a/x.rs` and `src/a/x/mod.rs` → `[a, x]`).
fn module_path(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap();
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().to_string())
        .collect();
    let last = parts.pop().unwrap();
    if last != "mod.rs" {
        parts.push(last.trim_end_matches(".rs").to_string());
    }
    parts
}

/// The module paths named in `text` by `crate::a::b` and `super::b` (from the file at `own`),
/// each cut to two parts.
fn module_refs(text: &str, own: &[String]) -> Vec<Vec<String>> {
    let word = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out = Vec::new();
    for (prefix, base) in [
        ("crate::", Vec::new()),
        ("super::", own[..own.len().saturating_sub(1)].to_vec()),
    ] {
        let mut rest = text;
        while let Some(i) = rest.find(prefix) {
            // `crate::` inside `softq::crate::` cannot occur; `super::super::` is rare enough
            // to read as `super::` of `super`'s name.
            rest = &rest[i + prefix.len()..];
            let mut path = base.clone();
            let mut tail = rest;
            while path.len() < 2 {
                let w = word(tail);
                if w.is_empty() {
                    break;
                }
                path.push(w.clone());
                tail = &tail[w.len()..];
                match tail.strip_prefix("::") {
                    Some(t) => tail = t,
                    None => break,
                }
            }
            if !path.is_empty() {
                out.push(path);
            }
        }
    }
    out
}

/// A cycle of `edges` (as node names in order), if there is one.
fn find_cycle(
    edges: &std::collections::BTreeMap<String, std::collections::BTreeSet<String>>,
) -> Option<Vec<String>> {
    fn visit(
        n: &str,
        edges: &std::collections::BTreeMap<String, std::collections::BTreeSet<String>>,
        state: &mut std::collections::BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(n.to_string(), 1);
        stack.push(n.to_string());
        for m in edges.get(n).into_iter().flatten() {
            match state.get(m.as_str()).copied().unwrap_or(0) {
                1 => {
                    let at = stack.iter().position(|s| s == m).unwrap();
                    let mut cycle = stack[at..].to_vec();
                    cycle.push(m.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(m, edges, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(n.to_string(), 2);
        None
    }
    let mut state = std::collections::BTreeMap::new();
    for n in edges.keys() {
        if state.get(n.as_str()).copied().unwrap_or(0) == 0 {
            if let Some(c) = visit(n, edges, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn no_cycle_between_modules_of_a_layer_or_submodules_of_a_module() {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut top: std::collections::BTreeMap<String, std::collections::BTreeSet<String>> =
        Default::default();
    let mut sub: std::collections::BTreeMap<String, std::collections::BTreeSet<String>> =
        Default::default();
    for file in &files {
        let own = module_path(&src, file);
        if own.is_empty() || own[0] == "lib" || own[0] == "main" {
            continue;
        }
        let text = std::fs::read_to_string(file).unwrap();
        for used in module_refs(&text, &own) {
            if used[0] != own[0] && layer(&used[0]).is_some() {
                top.entry(own[0].clone())
                    .or_default()
                    .insert(used[0].clone());
            }
            // Siblings only: a parent's `mod.rs` and its children use each other by design.
            if own.len() >= 2 && used.len() == 2 && used[0] == own[0] && used[1] != own[1] {
                let child = |p: &str| {
                    src.join(&own[0]).join(format!("{p}.rs")).is_file()
                        || src.join(&own[0]).join(p).join("mod.rs").is_file()
                };
                if child(&used[1]) {
                    sub.entry(format!("{}::{}", own[0], own[1]))
                        .or_default()
                        .insert(format!("{}::{}", used[0], used[1]));
                }
            }
        }
    }
    assert!(
        top.len() > 10 && !sub.is_empty(),
        "the reader found too few imports"
    );
    if let Some(c) = find_cycle(&top) {
        panic!("modules importing each other in a cycle: {}", c.join(" → "));
    }
    if let Some(c) = find_cycle(&sub) {
        panic!(
            "submodules importing each other in a cycle: {}",
            c.join(" → ")
        );
    }
}

#[test]
fn the_cycle_finder_finds_a_cycle_and_only_one() {
    let edges = |pairs: &[(&str, &str)]| {
        let mut m: std::collections::BTreeMap<String, std::collections::BTreeSet<String>> =
            Default::default();
        for (a, b) in pairs {
            m.entry(a.to_string()).or_default().insert(b.to_string());
        }
        m
    };
    assert_eq!(
        find_cycle(&edges(&[
            ("tensor::gemm", "tensor::pool"),
            ("tensor::pool", "tensor::gemm")
        ])),
        Some(vec![
            "tensor::gemm".into(),
            "tensor::pool".into(),
            "tensor::gemm".into()
        ])
    );
    assert_eq!(
        find_cycle(&edges(&[("a", "b"), ("b", "c"), ("a", "c")])),
        None
    );
    assert_eq!(
        module_refs(
            "use super::pool::threads; crate::nn::Adam",
            &["tensor".into(), "gemm".into()]
        ),
        vec![
            vec!["nn".to_string(), "Adam".to_string()],
            vec!["tensor".to_string(), "pool".to_string()]
        ]
    );
}
