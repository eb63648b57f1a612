//! `softq migrate`: a results folder's `digests.csv` files rewritten so that each stage's
//! digest names its data ([`crate::artifact::digest`]), from the artifacts already in a
//! store — nothing is computed. Stage hashes do not change, so a cache stays valid across the
//! change: a row whose stage is cached, with the file bytes the row records, takes the
//! artifact's data digest (and the cached manifest is upgraded); a row whose stage is not
//! cached keeps the digest of file bytes it has, which `softq diff` and `reproduce --check`
//! still compare by where the bytes are equal (unequal bytes decide nothing: the writer changed
//! with data digests). A cached artifact that is not the row's result refuses the whole
//! migration (nothing is written).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::diff::{parse_csv, recorded_digests};
use super::summary::digest_table;
use crate::artifact::digest::{files_digest, Digests};
use crate::artifact::{DigestOf, Frame, Manifest, MANIFEST};
use crate::error::{Error, IoContext, Result};
use crate::runner::Store;

/// What a migration did.
#[derive(Debug, Default, PartialEq)]
pub struct Migration {
    /// `digests.csv` files rewritten.
    pub files: usize,
    /// Stage rows now named by their data digest.
    pub by_data: usize,
    /// Cached manifests from before logical digests rewritten with their data digest.
    pub manifests_upgraded: usize,
    /// Stage rows left with the digest of file bytes (stage not in the store).
    pub by_bytes: usize,
}

/// Migrates every `<results>/<experiment>/digests.csv` against the artifacts of `store`.
pub fn migrate(results: &Path, store: &Store) -> Result<Migration> {
    let mut m = Migration::default();
    let mut rewritten: Vec<(PathBuf, Frame)> = Vec::new();
    let mut conflicts = Vec::new();
    let mut verified: BTreeMap<PathBuf, Manifest> = BTreeMap::new();
    let mut upgrades: Vec<(PathBuf, Manifest)> = Vec::new();
    for path in digest_files(results)? {
        let text = std::fs::read_to_string(&path).ctx(|| format!("reading {}", path.display()))?;
        let rows = parse_csv(&text);
        let Some((header, body)) = rows.split_first() else {
            continue;
        };
        let mut cols: [Vec<String>; 6] = Default::default();
        for row in body {
            let map: BTreeMap<String, String> =
                header.iter().cloned().zip(row.iter().cloned()).collect();
            let field = |c: &str| map.get(c).cloned().unwrap_or_default();
            let mut digests = recorded_digests(&map);
            let dir = store.dir(&field("kind"), &field("hash"));
            if dir.join(MANIFEST).is_file() {
                // Each cached stage is verified once, however many rows name it.
                if !verified.contains_key(&dir) {
                    let recorded = crate::runner::read_manifest(&dir)?;
                    // Every file checked against its SHA-256; the manifest returned names data.
                    let manifest = crate::runner::verify_dir(&dir)?;
                    if recorded.digest_of == DigestOf::Files {
                        upgrades.push((dir.clone(), manifest.clone()));
                    }
                    verified.insert(dir.clone(), manifest);
                }
                let manifest = &verified[&dir];
                let ours = Digests {
                    data: Some(manifest.digest.clone()),
                    files: Some(files_digest(&manifest.files)),
                };
                // The row's record must be the cached artifact's: its data digest where it has
                // one, else its file bytes exactly (the artifact the old writer wrote); a row
                // that records nothing takes the store's.
                let matches = match (&digests.data, &digests.files) {
                    (Some(d), _) => ours.data.as_ref() == Some(d),
                    (None, Some(f)) => ours.files.as_ref() == Some(f),
                    (None, None) => true,
                };
                if matches {
                    digests = ours;
                } else {
                    conflicts.push(format!(
                        "{}: stage {} {} ({}): the cached artifact {} is not the result this file records (another result, or files of another writer: migrate with the cache of the run that wrote this file)",
                        path.display(),
                        field("stage"),
                        field("point"),
                        &field("hash")[..12.min(field("hash").len())],
                        dir.display()
                    ));
                }
            }
            if digests.data.is_some() {
                m.by_data += 1;
            } else {
                m.by_bytes += 1;
            }
            let values = [
                field("stage"),
                field("point"),
                field("kind"),
                field("hash"),
                digests.data.unwrap_or_default(),
                digests.files.unwrap_or_default(),
            ];
            for (c, v) in cols.iter_mut().zip(values) {
                c.push(v);
            }
        }
        rewritten.push((path, digest_table(cols)));
    }
    if !conflicts.is_empty() {
        return Err(Error::Failed(format!(
            "migrate: {} stage(s) differ from the store, nothing written:\n  {}",
            conflicts.len(),
            conflicts.join("\n  ")
        )));
    }
    for (dir, manifest) in &upgrades {
        crate::runner::write_manifest(dir, manifest)?;
    }
    m.manifests_upgraded = upgrades.len();
    for (path, frame) in &rewritten {
        super::write_csv_atomic(frame, path)?;
    }
    m.files = rewritten.len();
    Ok(m)
}

/// `<results>/<experiment>/digests.csv`, sorted.
fn digest_files(results: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(results).ctx(|| format!("reading {}", results.display()))?;
    for entry in entries.flatten() {
        let path = entry.path().join("digests.csv");
        if entry.file_name() != "cache" && path.is_file() {
            out.push(path);
        }
    }
    out.sort();
    Ok(out)
}
