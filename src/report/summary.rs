//! An experiment's `summary.md` and `results/REPORT.md` over every experiment: digests, claims
//! and the tables inline.

use super::*;
use crate::error::InputError;

pub(super) fn summary_text(exp: &Experiment, digests: &Frame, body: &str) -> String {
    let mut s = String::new();
    writeln!(s, "# {}\n", exp.title).expect("string");
    writeln!(s, "- experiment: `{}` ({})", exp.name, exp.path.display()).expect("string");
    writeln!(s, "- reproduces: {}", exp.reproduces.join(", ")).expect("string");
    writeln!(s, "- profile: `{}`", exp.profile).expect("string");
    if !exp.description.is_empty() {
        writeln!(s, "\n{}", exp.description.trim()).expect("string");
    }
    writeln!(s, "\n## Stages\n\n| stage | grid point | kind | hash | result digest |\n|---|---|---|---|---|").expect("string");
    let col = |name: &str| match digests.get(name) {
        Some(Values::Str(v)) => v.as_slice(),
        _ => unreachable!("digests_frame writes text columns"),
    };
    let (stage, point, kind, hash, digest) = (
        col("stage"),
        col("point"),
        col("kind"),
        col("hash"),
        col("digest"),
    );
    for r in 0..stage.len() {
        writeln!(
            s,
            "| {} | {} | {} | `{}` | `{}` |",
            stage[r],
            point[r],
            kind[r],
            &hash[r][..12],
            &digest[r][..16]
        )
        .expect("string");
    }
    s.push_str(body);
    s
}

/// Every stage of an experiment with its hash and result digests (what `softq diff` compares):
/// `digest` names the data, `files_digest` the files' bytes (which an encoder may change).
pub(super) fn digests_frame(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
) -> Result<Frame> {
    let mut cols: [Vec<String>; 6] = Default::default();
    for (i, hashes) in eplan.points.iter().enumerate() {
        for (name, hash) in hashes {
            let node = plan.node(hash).expect("planned");
            let digests = crate::runner::digests(&store.dir_of(node))?;
            let row = [
                name.clone(),
                point_suffix(exp, i).trim().to_string(),
                node.kind().to_string(),
                hash.clone(),
                digests.data.unwrap_or_default(),
                digests.files.unwrap_or_default(),
            ];
            for (c, v) in cols.iter_mut().zip(row) {
                c.push(v);
            }
        }
    }
    Ok(digest_table(cols))
}

/// `digests.csv`'s table from its columns' cells, in the order of [`DIGEST_COLUMNS`].
pub(super) fn digest_table(cols: [Vec<String>; 6]) -> Frame {
    let mut f = Frame::new();
    for (name, c) in DIGEST_COLUMNS.iter().zip(cols) {
        f.push(name, Values::Str(c));
    }
    f
}

/// The columns of `digests.csv`.
pub const DIGEST_COLUMNS: [&str; 6] = ["stage", "point", "kind", "hash", "digest", "files_digest"];

/// Markdown-safe table cell.
pub(super) fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The claims table: claim, the paper's words, where, the paper's figure, ours, verdict; with
/// `linked`, an experiment column in front linking to each experiment's claims in detail.
pub(super) fn claims_table(results: &[&claims::ClaimResult], linked: bool) -> String {
    let rows: Vec<ClaimRow> = results.iter().map(|r| ClaimRow::of(r)).collect();
    claim_rows_table(&rows, linked)
}

/// The header of the claims table, then `rows` (each with its experiment's link when
/// `linked`).
fn claim_rows_table(rows: &[ClaimRow], linked: bool) -> String {
    let mut s = String::new();
    if linked {
        s.push_str("| experiment ");
    }
    s.push_str(CLAIMS_HEADER);
    s.push('\n');
    if linked {
        s.push_str("|---");
    }
    s.push_str("|---|---|---|---|---|---|\n");
    for r in rows {
        if linked {
            write!(s, "| [{0}]({0}/summary.md#claims) ", r.experiment).expect("string");
        }
        writeln!(s, "{}", r.cells).expect("string");
    }
    s
}

/// The claims table's header without the experiment column (as `summary.md` has it).
const CLAIMS_HEADER: &str = "| claim | paper says | where | paper | ours | verdict |";

/// One row of the claims table: its experiment, its verdict's label (`reproduced`, ...) and
/// its cells from the claim on (`| `id` | ... |`).
#[derive(Clone)]
struct ClaimRow {
    experiment: String,
    label: String,
    cells: String,
}

impl ClaimRow {
    fn of(r: &claims::ClaimResult) -> ClaimRow {
        ClaimRow {
            experiment: r.experiment.clone(),
            label: r.verdict.label().to_string(),
            cells: format!(
                "| `{}` | “{}” | {} | {} | {} | {} |",
                r.spec.id.0,
                cell(&r.spec.says),
                cell(&r.spec.at),
                cell(&r.spec.paper),
                cell(&r.ours()),
                cell(&r.verdict_line())
            ),
        }
    }
}

/// Rows of a table REPORT.md shows inline; longer ones are linked.
pub(super) const INLINE_ROWS: usize = 15;

/// One experiment of REPORT.md.
pub struct ReportEntry {
    pub experiment: Experiment,
    /// `None` when some stage is not computed yet.
    pub rendered: Option<Rendered>,
    /// When it is not rendered here: what an earlier render committed, if any.
    pub committed: Option<Committed>,
}

/// An experiment's outputs as an earlier render committed them to the results folder, read
/// back when its stages are not in this cache (a fresh clone, another machine): the claim rows
/// of its `summary.md` with each claim's verdict from its `claims.csv`, and its tables'
/// Markdown. So REPORT.md covers every experiment without recomputing the ones this cache
/// lacks, and says which sections are such (and whether their spec changed since).
pub struct Committed {
    rows: Vec<ClaimRow>,
    tables_md: Vec<(String, String, usize)>,
    figure_titles: Vec<(String, String)>,
    /// Stages this spec plans whose hash the committed `digests.csv` does not list (0: the
    /// committed render is of this very spec), of `planned`.
    pub stale: usize,
    pub planned: usize,
}

/// What `results/<experiment>/` holds of an earlier render of `exp`, `None` without its
/// `summary.md`. A claim row without a verdict in `claims.csv`, or the reverse, is an error
/// naming the files: they were written together, so one without the other is damage.
pub fn committed(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    results: &Path,
) -> Result<Option<Committed>> {
    let dir = results.join(&exp.name);
    let summary = dir.join("summary.md");
    if !summary.is_file() {
        return Ok(None);
    }
    let read =
        |path: &Path| std::fs::read_to_string(path).ctx(|| format!("reading {}", path.display()));
    let text = read(&summary)?;
    let verdicts = super::readme::verdicts(results, &exp.name)?;
    let mut rows = Vec::new();
    let mut lines = text.lines().skip_while(|l| *l != CLAIMS_HEADER).skip(2);
    for line in lines.by_ref().take_while(|l| l.starts_with("| `")) {
        let id = line[3..].split('`').next().unwrap_or_default();
        let Some((_, label, _)) = verdicts.iter().find(|(v, ..)| v == id) else {
            return Err(InputError::at_path(
                &summary,
                format!(
                    "claim `{id}` has no verdict in {}",
                    dir.join("claims.csv").display()
                ),
            )
            .into());
        };
        rows.push(ClaimRow {
            experiment: exp.name.clone(),
            label: label.clone(),
            cells: line.to_string(),
        });
    }
    if rows.len() != verdicts.len() {
        return Err(InputError::at_path(
            &summary,
            format!(
                "{} claim row(s) in its claims table, {} claim(s) in claims.csv",
                rows.len(),
                verdicts.len()
            ),
        )
        .into());
    }
    let mut tables_md = Vec::new();
    for spec in &exp.tables {
        let path = dir.join(format!("{}.md", spec.name.0));
        if path.is_file() {
            let md = read(&path)?;
            // The header and its rule are not rows; a note after the table is not either.
            let table_rows = md.lines().take_while(|l| l.starts_with('|')).count();
            tables_md.push((spec.name.0.clone(), md, table_rows.saturating_sub(2)));
        }
    }
    let figure_titles = exp
        .figures
        .iter()
        .map(|f| (f.name.0.clone(), f.title.clone()))
        .collect();
    let digests = dir.join("digests.csv");
    let recorded: Vec<String> = if digests.is_file() {
        super::diff::keyed(&read(&digests)?, &["hash"])
            .into_keys()
            .flatten()
            .collect()
    } else {
        Vec::new()
    };
    let planned: Vec<&String> = eplan.points.iter().flat_map(|p| p.values()).collect();
    let stale = planned.iter().filter(|h| !recorded.contains(h)).count();
    Ok(Some(Committed {
        rows,
        tables_md,
        figure_titles,
        stale,
        planned: planned.len(),
    }))
}

/// Writes `results/REPORT.md`, first screen first: the claims and their verdicts over every
/// experiment, then per experiment its figures, its key table and links to the rest.
pub fn write_report(entries: &[ReportEntry], paths: &Paths) -> Result<PathBuf> {
    let mut s = String::from("# softq reproduction report\n\n");
    let all: Vec<ClaimRow> = entries
        .iter()
        .flat_map(|e| match (&e.rendered, &e.committed) {
            (Some(r), _) => r.claims.iter().map(ClaimRow::of).collect(),
            (None, Some(c)) => c.rows.iter().map(ClaimRow::clone).collect(),
            (None, None) => Vec::new(),
        })
        .collect();
    let profiles: Vec<String> = {
        let mut p: Vec<String> = entries
            .iter()
            .map(|e| format!("`{}`", e.experiment.profile))
            .collect();
        p.dedup();
        p
    };
    writeln!(
        s,
        "Generated by `softq report` from the run's artifacts (profile {}). Each claim of the paper is \
         decided on our numbers: means with 95 % percentile-bootstrap intervals (10 000 resamples, \
         stratified by grid point, seeded from the spec, so this file is bit-identical across \
         renders); order claims on the interval of the difference of means, with the probability of \
         improvement P(a > b). With 3 seeds per cell an interval is coarse: details under each \
         experiment's summary.\n",
        profiles.join(", ")
    )
    .expect("string");
    let count = |label: &str| all.iter().filter(|c| c.label == label).count();
    writeln!(
        s,
        "## Claims\n\n{} claims: **{} reproduced**, {} partly, {} not reproduced, {} not comparable.\n",
        all.len(),
        count("reproduced"),
        count("partly"),
        count("not reproduced"),
        count("not comparable")
    )
    .expect("string");
    s.push_str(&claim_rows_table(&all, true));
    experiments_index(&mut s, entries);
    for e in entries {
        match (&e.rendered, &e.committed) {
            (Some(r), _) => {
                experiment_section(&mut s, &e.experiment, &r.figure_titles, &r.tables_md, None)
            }
            (None, Some(c)) => experiment_section(
                &mut s,
                &e.experiment,
                &c.figure_titles,
                &c.tables_md,
                Some(c),
            ),
            (None, None) => {}
        }
    }
    let path = paths.results.join("REPORT.md");
    write_atomic(&path, s.as_bytes())?;
    Ok(path)
}

/// The index of experiments: what each reproduces, its profile, and what it rendered.
fn experiments_index(s: &mut String, entries: &[ReportEntry]) {
    s.push_str(
        "\n## Experiments\n\n| experiment | reproduces | profile | outputs |\n|---|---|---|---|\n",
    );
    for e in entries {
        let exp = &e.experiment;
        let status = match &e.rendered {
            Some(r) => format!(
                "[summary]({}/summary.md) (stage hashes, digests, every table): {} table(s), {} figure(s), {} claim(s){}",
                exp.name,
                r.tables.len(),
                r.figures.len(),
                r.claims.len(),
                if r.missing.is_empty() {
                    String::new()
                } else {
                    format!(
                        "; **incomplete: {} grid point(s) failed or not run**",
                        r.missing.len()
                    )
                }
            ),
            None => match &e.committed {
                Some(c) => format!(
                    "[summary]({}/summary.md) as committed ({}): {} table(s), {} figure(s), {} claim(s)",
                    exp.name,
                    committed_state(c),
                    c.tables_md.len(),
                    c.figure_titles.len(),
                    c.rows.len()
                ),
                None => "not run yet".to_string(),
            },
        };
        writeln!(
            s,
            "| `{}` | {} | `{}` | {status} |",
            exp.name,
            exp.reproduces.join(", "),
            exp.profile
        )
        .expect("string");
    }
}

/// How a committed render stands to this spec, for REPORT.md.
fn committed_state(c: &Committed) -> String {
    if c.stale == 0 {
        "its stages are not in this cache; their hashes match this spec".to_string()
    } else {
        format!(
            "rendered from an earlier spec: {} of its {} stage hashes differ; rerun it to update",
            c.stale, c.planned
        )
    }
}

/// One experiment's section: its figures, its first table inline when short, links to the
/// rest; a committed render says so first.
fn experiment_section(
    s: &mut String,
    exp: &Experiment,
    figure_titles: &[(String, String)],
    tables_md: &[(String, String, usize)],
    committed: Option<&Committed>,
) {
    writeln!(s, "\n---\n\n## {}\n\nReproduces {}. [Summary]({}/summary.md): stage hashes, result digests, every table, claims in detail.\n", exp.title, exp.reproduces.join(", "), exp.name).expect("string");
    if let Some(c) = committed {
        writeln!(
            s,
            "*As committed by an earlier render ({}).*\n",
            committed_state(c)
        )
        .expect("string");
    }
    for (name, title) in figure_titles {
        writeln!(s, "![{title}](../figures/{}/{name}.svg)\n", exp.name).expect("string");
    }
    if let Some((name, md, rows)) = tables_md.first() {
        if *rows <= INLINE_ROWS {
            writeln!(s, "Table `{name}`:\n\n{md}").expect("string");
        }
    }
    let links: Vec<String> = tables_md
        .iter()
        .map(|(name, _, rows)| {
            format!(
                "`{name}` ([csv]({0}/{name}.csv), [md]({0}/{name}.md), {rows} rows)",
                exp.name
            )
        })
        .collect();
    writeln!(s, "Tables: {}.", links.join(", ")).expect("string");
}

/// An experiment cut to its grid points whose every stage is committed (after a run with
/// failed trials under `--keep-going`), with the labels of the points left out; `None` when
/// no point is complete.
pub fn complete_part(
    exp: &Experiment,
    eplan: &ExperimentPlan,
    plan: &Plan,
    store: &Store,
) -> Option<(Experiment, ExperimentPlan, Vec<String>)> {
    let done: Vec<bool> = eplan
        .points
        .iter()
        .map(|p| {
            p.values()
                .all(|h| plan.node(h).is_some_and(|n| store.has(n)))
        })
        .collect();
    if !done.contains(&true) {
        return None;
    }
    fn kept<T: Clone>(all: &[T], done: &[bool]) -> Vec<T> {
        all.iter()
            .zip(done)
            .filter(|(_, d)| **d)
            .map(|(p, _)| p.clone())
            .collect()
    }
    let mut part = exp.clone();
    let mut part_plan = eplan.clone();
    part.points = kept(&exp.points, &done);
    part_plan.points = kept(&eplan.points, &done);
    let missing = (0..exp.points.len())
        .filter(|&i| !done[i])
        .map(|i| point_suffix(exp, i).trim().to_string())
        .collect();
    Some((part, part_plan, missing))
}
