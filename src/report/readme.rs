//! The verdict summary on the README's first screen, between [`BEGIN`] and [`END`]: the count
//! of claims by verdict and one line per claim, made from the specs' claims and each
//! experiment's `claims.csv`. `softq report` rewrites it when it renders into the default
//! results folder; `tests/readme.rs` fails when the README's block differs from what the
//! committed `results/` give.

use std::fmt::Write as _;
use std::path::Path;

use crate::error::{IoContext, Result};
use crate::spec::Experiment;

pub const BEGIN: &str = "<!-- verdicts:begin (written by `softq report`) -->";
pub const END: &str = "<!-- verdicts:end -->";

/// The verdict of each claim in an experiment's `claims.csv` (`id,verdict,rests_on,...`; ids,
/// verdicts and what they rest on hold no commas or quotes; files written before `rests_on`
/// have none), in file order: (id, verdict, rests on).
pub(super) fn verdicts(results: &Path, experiment: &str) -> Result<Vec<(String, String, String)>> {
    let path = results.join(experiment).join("claims.csv");
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(&path).ctx(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let with_basis = lines
        .next()
        .is_some_and(|h| h.split(',').nth(2) == Some("rests_on"));
    let mut out: Vec<(String, String, String)> = Vec::new();
    for line in lines {
        let mut cells = line.splitn(4, ',');
        let (Some(id), Some(verdict)) = (cells.next(), cells.next()) else {
            continue;
        };
        let basis = if with_basis { cells.next() } else { None };
        if out.last().is_none_or(|(last, _, _)| last != id) && !id.is_empty() {
            let basis = basis.unwrap_or_default().to_string();
            out.push((id.to_string(), verdict.to_string(), basis));
        }
    }
    Ok(out)
}

/// The block's Markdown (without the markers).
pub fn summary(experiments: &[Experiment], results: &Path) -> Result<String> {
    let mut rows = Vec::new();
    for e in experiments {
        let decided = verdicts(results, &e.name)?;
        for claim in &e.claims {
            if let Some((_, verdict, basis)) = decided.iter().find(|(id, ..)| *id == claim.id.0) {
                rows.push((e.name.clone(), claim, verdict.clone(), basis.clone()));
            }
        }
    }
    let count = |v: &str| rows.iter().filter(|(_, _, x, _)| x == v).count();
    let mut s = String::new();
    writeln!(
        s,
        "{} claims of the paper, decided on the committed run: **{} reproduced**, {} partly, \
         {} not reproduced, {} not comparable ([results/REPORT.md](results/REPORT.md) has our \
         numbers beside the paper's and the reasons).\n",
        rows.len(),
        count("reproduced"),
        count("partly"),
        count("not reproduced"),
        count("not comparable")
    )
    .expect("string");
    s.push_str("| experiment | claim | where | verdict |\n|---|---|---|---|\n");
    for (experiment, claim, verdict, basis) in &rows {
        let mut shown = match verdict.as_str() {
            "reproduced" => "**reproduced**".to_string(),
            v => v.to_string(),
        };
        if !basis.is_empty() {
            write!(shown, " (on {basis})").expect("string");
        }
        writeln!(
            s,
            "| {experiment} | `{}` | {} | {shown} |",
            claim.id.0,
            claim.at.replace('|', "\\|")
        )
        .expect("string");
    }
    Ok(s)
}

/// `readme` with its block replaced by `block`; `None` when it has no markers.
pub fn with_block(readme: &str, block: &str) -> Option<String> {
    let start = readme.find(BEGIN)? + BEGIN.len();
    let end = start + readme[start..].find(END)?;
    Some(format!("{}\n{block}{}", &readme[..start], &readme[end..]))
}

/// The block the README holds now (between the markers), if any.
pub fn block(readme: &str) -> Option<&str> {
    let start = readme.find(BEGIN)? + BEGIN.len();
    let end = start + readme[start..].find(END)?;
    Some(
        readme[start..end]
            .strip_prefix('\n')
            .unwrap_or(&readme[start..end]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_block_is_replaced_between_its_markers_only() {
        let readme = format!("top\n{BEGIN}\nold\n{END}\nbottom\n");
        let new = with_block(&readme, "new\n").unwrap();
        assert_eq!(new, format!("top\n{BEGIN}\nnew\n{END}\nbottom\n"));
        assert_eq!(block(&new), Some("new\n"));
        assert_eq!(with_block("no markers", "x"), None);
    }
}
