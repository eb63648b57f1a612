//! `softq diff`: two runs' rendered results compared — stage digests (`digests.csv`), claim
//! verdicts (`claims.csv`) and every cell of every table — as Markdown. A run is a results
//! folder, or `git:REV` for the results folder as committed at a revision (default `git:HEAD`,
//! the committed reference run).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::artifact::digest::Digests;
use crate::error::{InputError, Result};

/// A run to compare.
#[derive(Debug, Clone)]
pub enum Run {
    Dir(PathBuf),
    /// The results folder `dir` as committed at `rev` (`dir` inside a git work tree).
    Git {
        dir: PathBuf,
        rev: String,
    },
}

impl Run {
    /// `git:REV` or a folder. `git:REV` is the results folder `results` as committed at REV
    /// when `results` is inside a git work tree; a results folder outside one (a long run
    /// kept under /var/tmp, as the README suggests) is compared with the repository's own,
    /// `./results` of the working directory, which is where the reference run is committed.
    pub fn parse(arg: &str, results: &Path) -> Run {
        match arg.strip_prefix("git:") {
            Some(rev) => Run::Git {
                dir: if in_git_work_tree(results) {
                    results.to_path_buf()
                } else {
                    PathBuf::from(COMMITTED_RESULTS)
                },
                rev: rev.to_string(),
            },
            None => Run::Dir(PathBuf::from(arg)),
        }
    }

    /// Fails, with the reason, when the run cannot be read: for `reproduce --check` to say so
    /// before hours of stages rather than after.
    pub fn readable(&self) -> Result<()> {
        self.files().map(|_| ())
    }

    fn describe(&self) -> String {
        match self {
            Run::Dir(d) => format!("`{}`", d.display()),
            Run::Git { dir, rev } => format!("`{}` at git `{rev}`", dir.display()),
        }
    }

    /// The rendered CSV files, `<experiment>/<name>.csv`, sorted.
    fn files(&self) -> Result<Vec<String>> {
        let mut out: Vec<String> = match self {
            Run::Dir(d) => {
                let entries = std::fs::read_dir(d).map_err(|e| {
                    InputError::at_path(d, format!("cannot read results folder: {e}"))
                })?;
                let mut files = Vec::new();
                for exp in entries.flatten() {
                    let name = exp.file_name().to_string_lossy().to_string();
                    if name == "cache" || !exp.path().is_dir() {
                        continue;
                    }
                    files.extend(
                        csv_names(&exp.path())
                            .into_iter()
                            .map(|f| format!("{name}/{f}")),
                    );
                }
                files
            }
            Run::Git { dir, rev } => git(dir, &["ls-tree", "-r", "--name-only", rev, "--", "."])?
                .lines()
                .filter(|l| l.ends_with(".csv") && l.matches('/').count() == 1)
                .filter(|l| !l.starts_with("cache/"))
                .map(str::to_string)
                .collect(),
        };
        out.sort();
        Ok(out)
    }

    /// The wall-clock tables, `<experiment>/measured/<name>.csv`, sorted (a folder run only:
    /// git never holds them).
    fn measured_files(&self) -> Vec<String> {
        let Run::Dir(d) = self else {
            return Vec::new();
        };
        let mut files = Vec::new();
        for exp in std::fs::read_dir(d).into_iter().flatten().flatten() {
            let name = exp.file_name().to_string_lossy().to_string();
            let dir = exp.path().join(super::MEASURED_DIR);
            files.extend(
                csv_names(&dir)
                    .into_iter()
                    .map(|f| format!("{name}/{}/{f}", super::MEASURED_DIR)),
            );
        }
        files.sort();
        files
    }

    fn read(&self, rel: &str) -> Result<String> {
        match self {
            Run::Dir(d) => {
                let path = d.join(rel);
                std::fs::read_to_string(&path)
                    .map_err(|e| InputError::at_path(&path, format!("cannot read: {e}")).into())
            }
            Run::Git { dir, rev } => git(dir, &["show", &format!("{rev}:./{rel}")]),
        }
    }
}

/// Every stage digest a run's `digests.csv` files record: hash → digests.
pub fn stage_digests(run: &Run) -> Result<BTreeMap<String, Digests>> {
    let mut out = BTreeMap::new();
    for file in run.files()?.iter().filter(|f| f.ends_with("/digests.csv")) {
        for row in keyed(&run.read(file)?, &["hash"]).into_values() {
            if let Some(hash) = row.get("hash") {
                out.insert(hash.clone(), recorded_digests(&row));
            }
        }
    }
    Ok(out)
}

/// A `digests.csv` row's digests. A file written before logical digests has no
/// `files_digest` column: its `digest` is of the files' bytes.
pub fn recorded_digests(row: &BTreeMap<String, String>) -> Digests {
    let get = |c: &str| row.get(c).filter(|v| !v.is_empty()).cloned();
    if row.contains_key("files_digest") {
        Digests {
            data: get("digest"),
            files: get("files_digest"),
        }
    } else {
        Digests {
            data: None,
            files: get("digest"),
        }
    }
}

/// Names of the CSV files directly in `dir` (not hidden temporaries); none if it is absent.
fn csv_names(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|f| f.file_name().to_string_lossy().to_string())
        .filter(|f| f.ends_with(".csv") && !f.starts_with('.'))
        .collect()
}

/// `rel` of `run` if its file list has it, else empty (a file only one run has).
fn read_listed(run: &Run, files: &[String], rel: &str) -> Result<String> {
    if files.iter().any(|f| f == rel) {
        run.read(rel)
    } else {
        Ok(String::new())
    }
}

/// Where the reference run is committed, relative to the repository's root (the default
/// `--results`).
const COMMITTED_RESULTS: &str = "results";

/// Whether `dir` exists and is inside a git work tree.
fn in_git_work_tree(dir: &Path) -> bool {
    git(dir, &["rev-parse", "--is-inside-work-tree"]).is_ok_and(|out| out.trim() == "true")
}

fn git(dir: &Path, args: &[&str]) -> Result<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(dir)
        .args(args)
        .output()
        .map_err(|e| InputError::at_path(dir, format!("cannot run git: {e}")))?;
    if !out.status.success() {
        return Err(InputError::at_path(
            dir,
            format!(
                "git {} failed: {}, expected a results folder inside a git repository with that revision",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        )
        .into());
    }
    Ok(String::from_utf8_lossy(&out.stdout).to_string())
}

/// Rows of a CSV file (the header first), read with the `csv` crate: quoted fields may hold
/// commas, quotes and line breaks. Rows of unequal length are kept as they are.
pub fn parse_csv(text: &str) -> Vec<Vec<String>> {
    csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_reader(text.as_bytes())
        .records()
        .map_while(|r| r.ok())
        .map(|r| r.iter().map(str::to_string).collect())
        .collect()
}

/// What two runs differ in.
#[derive(Debug, Default)]
pub struct Diff {
    pub markdown: String,
    /// Stages whose digest or hash differs, or that only one run has.
    pub stages_changed: usize,
    /// Claims whose verdict differs (or that only one run has).
    pub verdicts_changed: usize,
    pub cells_changed: usize,
    /// Cells of the wall-clock tables (`measured/`) that differ: measurements, not results.
    pub measurements_changed: usize,
}

impl Diff {
    /// What `reproduce --check` fails on.
    pub fn differs(&self) -> bool {
        self.stages_changed > 0 || self.verdicts_changed > 0
    }
}

/// `(key columns) → row` of a CSV with a header.
pub(super) fn keyed(text: &str, key: &[&str]) -> BTreeMap<Vec<String>, BTreeMap<String, String>> {
    let rows = parse_csv(text);
    let Some((header, body)) = rows.split_first() else {
        return BTreeMap::new();
    };
    let mut out = BTreeMap::new();
    for row in body {
        let map: BTreeMap<String, String> =
            header.iter().cloned().zip(row.iter().cloned()).collect();
        let k = key
            .iter()
            .map(|c| map.get(*c).cloned().unwrap_or_default())
            .collect();
        out.insert(k, map);
    }
    out
}

/// Compares run `a` (the reference) with run `b`: stage digests, claim verdicts, table cells,
/// then the wall-clock measurements (reported, never a difference). With `only`, the
/// experiments of that list alone (a run of some experiments checked against a whole
/// reference).
pub fn diff(a: &Run, b: &Run, only: Option<&[String]>) -> Result<Diff> {
    let keep = |files: Vec<String>| -> Vec<String> {
        files
            .into_iter()
            .filter(|f| {
                only.is_none_or(|names| names.iter().any(|n| f.split('/').next() == Some(n)))
            })
            .collect()
    };
    let runs = Pair {
        a,
        b,
        fa: keep(a.files()?),
        fb: keep(b.files()?),
    };
    let mut d = Diff::default();
    let mut md = String::new();
    writeln!(
        md,
        "# softq diff\n\n- reference (a): {}\n- run (b): {}\n",
        a.describe(),
        b.describe()
    )
    .expect("string");
    let experiments: Vec<&str> = {
        let mut e: Vec<&str> = runs
            .fa
            .iter()
            .chain(&runs.fb)
            .filter(|f| f.ends_with("/digests.csv"))
            .map(|f| f.split('/').next().expect("experiment"))
            .collect();
        e.sort();
        e.dedup();
        e
    };
    d.stages_changed = stage_section(&runs, &experiments, &mut md)?;
    d.verdicts_changed = claim_section(&runs, &experiments, &mut md)?;
    d.cells_changed = table_section(&runs, &mut md)?;
    d.measurements_changed = measurement_section(a, b, &mut md)?;
    d.markdown = md;
    Ok(d)
}

/// Two runs and the result files each lists.
struct Pair<'a> {
    a: &'a Run,
    b: &'a Run,
    fa: Vec<String>,
    fb: Vec<String>,
}

impl Pair<'_> {
    /// `rel` of each run ("" where a run has no such file).
    fn read(&self, rel: &str) -> Result<(String, String)> {
        Ok((
            read_listed(self.a, &self.fa, rel)?,
            read_listed(self.b, &self.fb, rel)?,
        ))
    }
}

/// Stage instances whose hash or digest differs, with why: the count of those that differ.
fn stage_section(runs: &Pair, experiments: &[&str], md: &mut String) -> Result<usize> {
    let mut stage_rows = Vec::new();
    let mut equal = 0;
    let mut uncompared = 0;
    for exp in experiments {
        let (ta, tb) = runs.read(&format!("{exp}/digests.csv"))?;
        let ka = keyed(&ta, &["stage", "point"]);
        let kb = keyed(&tb, &["stage", "point"]);
        let keys: std::collections::BTreeSet<&Vec<String>> = ka.keys().chain(kb.keys()).collect();
        for k in keys {
            let get = |m: &BTreeMap<Vec<String>, BTreeMap<String, String>>, c: &str| {
                m.get(k)
                    .and_then(|r| r.get(c))
                    .cloned()
                    .unwrap_or_else(|| "–".into())
            };
            let (ha, hb) = (get(&ka, "hash"), get(&kb, "hash"));
            let digests = |m: &BTreeMap<Vec<String>, BTreeMap<String, String>>| {
                m.get(k).map(recorded_digests).unwrap_or_default()
            };
            let (ra, rb) = (digests(&ka), digests(&kb));
            let same = ra.same(&rb);
            if ha == hb && same == Some(true) {
                equal += 1;
                continue;
            }
            if ha == hb && same.is_none() && ha != "–" {
                // Only digests of file bytes to compare, and they differ: another writer (the
                // Parquet writer changed with data digests) or another result — bytes cannot
                // tell; the table cells and verdicts below still compare the values.
                uncompared += 1;
                continue;
            }
            let why = if ha == "–" {
                "only in b"
            } else if hb == "–" {
                "only in a"
            } else if ha != hb {
                "different config, input or code version"
            } else {
                "same inputs, different result: not deterministic, or a code change"
            };
            let (da, db) = (ra.shown(), rb.shown());
            stage_rows.push(format!(
                "| {exp} | {} | {} | `{}` | `{}` | `{}` | `{}` | {why} |",
                k[0],
                k[1],
                short(&ha),
                short(&hb),
                short(&da),
                short(&db)
            ));
        }
    }
    writeln!(
        md,
        "## Stages\n\n{} stage instance(s) (stage × grid point) identical, {} differ.\n",
        equal,
        stage_rows.len()
    )
    .expect("string");
    if uncompared > 0 {
        writeln!(
            md,
            "{uncompared} stage instance(s) with the same hash not compared: one run names them \
             by the bytes of their files only (written before data digests, by another Parquet \
             writer), and the bytes differ. `softq migrate --store <that run's results>` names \
             them by data; their tables' cells are compared below.\n"
        )
        .expect("string");
    }
    if !stage_rows.is_empty() {
        md.push_str("| experiment | stage | grid point | hash a | hash b | digest a | digest b | why |\n|---|---|---|---|---|---|---|---|\n");
        for r in &stage_rows {
            writeln!(md, "{r}").expect("string");
        }
    }
    Ok(stage_rows.len())
}

/// Claims whose verdict differs: their count.
fn claim_section(runs: &Pair, experiments: &[&str], md: &mut String) -> Result<usize> {
    let verdicts = |text: &str| -> BTreeMap<String, String> {
        keyed(text, &["id", "part"])
            .into_values()
            .map(|r| (r["id"].clone(), r["verdict"].clone()))
            .collect()
    };
    let mut claim_rows = Vec::new();
    for exp in experiments {
        let (ta, tb) = runs.read(&format!("{exp}/claims.csv"))?;
        let (va, vb) = (verdicts(&ta), verdicts(&tb));
        let ids: std::collections::BTreeSet<&String> = va.keys().chain(vb.keys()).collect();
        for id in ids {
            let (x, y) = (
                va.get(id).map_or("–", String::as_str),
                vb.get(id).map_or("–", String::as_str),
            );
            if x != y {
                claim_rows.push(format!("| {exp} | `{id}` | {x} | {y} |"));
            }
        }
    }
    writeln!(
        md,
        "\n## Claims\n\n{} verdict(s) changed.\n",
        claim_rows.len()
    )
    .expect("string");
    if !claim_rows.is_empty() {
        md.push_str("| experiment | claim | verdict a | verdict b |\n|---|---|---|---|\n");
        for r in &claim_rows {
            writeln!(md, "{r}").expect("string");
        }
    }
    Ok(claim_rows.len())
}

/// Cells that differ in every result table but the digests: their count.
fn table_section(runs: &Pair, md: &mut String) -> Result<usize> {
    md.push_str("\n## Tables\n\n");
    let mut any = false;
    let mut cells = 0;
    let only_b = runs.fb.iter().filter(|f| !runs.fa.contains(f));
    for file in runs.fa.iter().chain(only_b) {
        if file.ends_with("/digests.csv") {
            continue;
        }
        let (ta, tb) = runs.read(file)?;
        if let Some(n) = describe_table(md, file, &parse_csv(&ta), &parse_csv(&tb)) {
            any = true;
            cells += n;
        }
    }
    if !any {
        md.push_str("Every table cell identical.\n");
    }
    Ok(cells)
}

/// Wall-clock measurements (`measured/`, never committed) that both runs have: the count of
/// cells that differ, reported and never a difference.
fn measurement_section(a: &Run, b: &Run, md: &mut String) -> Result<usize> {
    let (ma, mb) = (a.measured_files(), b.measured_files());
    md.push_str("\n## Measurements\n\n");
    let both: Vec<&String> = ma.iter().filter(|f| mb.contains(f)).collect();
    if both.is_empty() {
        md.push_str(
            "Not compared: wall-clock columns are written to `measured/` beside each run's \
             results and never committed, and the two runs do not both have them.\n",
        );
    }
    let mut changed = 0;
    for file in both {
        let (ta, tb) = (parse_csv(&a.read(file)?), parse_csv(&b.read(file)?));
        match describe_table(md, file, &ta, &tb) {
            Some(n) => changed += n,
            None => writeln!(md, "- `{file}`: identical").expect("string"),
        }
    }
    Ok(changed)
}

/// Appends what changed between two parsed CSV tables of `file` to `md`: `None` when nothing
/// did, else the number of changed cells.
fn describe_table(
    md: &mut String,
    file: &str,
    ta: &[Vec<String>],
    tb: &[Vec<String>],
) -> Option<usize> {
    if ta.is_empty() || tb.is_empty() {
        let only = if ta.is_empty() { "b" } else { "a" };
        writeln!(md, "- `{file}`: only in {only}").expect("string");
        return Some(0);
    }
    let (ha, hb) = (&ta[0], &tb[0]);
    let mut changes = Vec::new();
    let mut max_rel: f64 = 0.0;
    for (r, (ra, rb)) in ta.iter().zip(tb).enumerate().skip(1) {
        for (c, name) in ha.iter().enumerate() {
            let Some(cb) = hb.iter().position(|n| n == name) else {
                continue;
            };
            let (x, y) = (
                ra.get(c).map_or("", String::as_str),
                rb.get(cb).map_or("", String::as_str),
            );
            if x == y {
                continue;
            }
            if let (Ok(p), Ok(q)) = (x.parse::<f64>(), y.parse::<f64>()) {
                let rel = (q - p).abs() / p.abs().max(q.abs()).max(f64::MIN_POSITIVE);
                max_rel = max_rel.max(rel);
                changes.push(format!(
                    "row {r}, `{name}`: {x} → {y} (Δ {:+.3e}, {:.2} %)",
                    q - p,
                    100.0 * rel
                ));
            } else {
                changes.push(format!("row {r}, `{name}`: `{x}` → `{y}`"));
            }
        }
    }
    let shape = ta.len() != tb.len() || ha != hb;
    if changes.is_empty() && !shape {
        return None;
    }
    write!(md, "- `{file}`: {} cell(s) changed", changes.len()).expect("string");
    if max_rel > 0.0 {
        write!(md, ", largest numeric change {:.2} %", 100.0 * max_rel).expect("string");
    }
    if shape {
        write!(
            md,
            "; shape {}×{} → {}×{}",
            ta.len() - 1,
            ha.len(),
            tb.len() - 1,
            hb.len()
        )
        .expect("string");
    }
    md.push('\n');
    for c in changes.iter().take(8) {
        writeln!(md, "  - {c}").expect("string");
    }
    if changes.len() > 8 {
        writeln!(md, "  - … {} more", changes.len() - 8).expect("string");
    }
    Some(changes.len())
}

/// The first 12 characters of a hash or digest (after `files:` for a digest of bytes).
fn short(s: &str) -> String {
    let (mark, hex) = s.split_at(if s.starts_with("files:") { 6 } else { 0 });
    format!("{mark}{}", &hex[..hex.len().min(12)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_fields_with_quotes_and_commas() {
        let rows = parse_csv("a,b,c\nx,\"[1, 2] / 3\",\"say \"\"hi\"\"\"\n");
        assert_eq!(rows[1], vec!["x", "[1, 2] / 3", "say \"hi\""]);
    }
}
