//! The content-addressed artifact store `results/cache/<stage-kind>/<hash>/`, its manifests,
//! atomic commits and the lock that keeps two processes from writing one results folder.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};

use crate::artifact::digest::{data_digest, files_digest, Digests};
use crate::artifact::{file_sha256, DigestOf, Manifest, MANIFEST};
use crate::error::{Error, InputError, IoContext, Result};
use crate::plan::{Node, CODE_VERSION};

pub struct Store {
    /// The results folder (default `results/`).
    pub results: PathBuf,
}

/// The manifest of the artifact folder `dir`.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST);
    let text = fs::read_to_string(&path).ctx(|| format!("reading {}", path.display()))?;
    toml::from_str(&text).map_err(|e| {
        InputError::at_path(&path, format!("corrupt manifest: {}", e.message().trim())).into()
    })
}

/// Artifact files of a folder (everything but the manifest), sorted; artifacts are flat.
fn artifact_files(dir: &Path) -> Result<Vec<String>> {
    let mut names = Vec::new();
    for entry in fs::read_dir(dir).ctx(|| format!("listing {}", dir.display()))? {
        let entry = entry.ctx(|| format!("listing {}", dir.display()))?;
        let name = entry.file_name().to_string_lossy().to_string();
        if name != MANIFEST {
            names.push(name);
        }
    }
    names.sort();
    Ok(names)
}

impl Store {
    pub fn new(results: &Path) -> Store {
        Store {
            results: results.to_path_buf(),
        }
    }

    pub fn cache(&self) -> PathBuf {
        self.results.join("cache")
    }

    pub fn dir(&self, kind: &str, hash: &str) -> PathBuf {
        self.cache().join(kind).join(hash)
    }

    pub fn dir_of(&self, node: &Node) -> PathBuf {
        self.dir(node.kind(), &node.hash)
    }

    /// Whether a committed artifact exists (its folder is only ever created by a rename).
    pub fn has(&self, node: &Node) -> bool {
        self.dir_of(node).join(MANIFEST).is_file()
    }

    pub fn manifest(&self, node: &Node) -> Result<Manifest> {
        read_manifest(&self.dir_of(node))
    }

    /// The manifests of every committed artifact of `kind` (unreadable ones skipped), sorted
    /// by hash.
    pub fn manifests_of_kind(&self, kind: &str) -> Vec<Manifest> {
        let dir = self.cache().join(kind);
        let mut dirs: Vec<PathBuf> = fs::read_dir(&dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.join(MANIFEST).is_file())
            .collect();
        dirs.sort();
        dirs.iter()
            .filter_map(|d| fs::read_to_string(d.join(MANIFEST)).ok())
            .filter_map(|t| toml::from_str(&t).ok())
            .collect()
    }

    /// Why `node` has to run: the cached artifact of its kind closest to it (fewest differing
    /// config keys, seed, inputs, code version) and what differs, or that there is none.
    pub fn why_run(&self, node: &Node) -> String {
        let want = toml::Value::try_from(&node.config).expect("stage configs serialise to TOML");
        let mut want_leaves = BTreeMap::new();
        leaves("", &want, &mut want_leaves);
        let mut best: Option<(usize, String, Vec<String>)> = None;
        for m in self.manifests_of_kind(node.kind()) {
            let mut have = BTreeMap::new();
            leaves("", &m.config, &mut have);
            let mut diffs = Vec::new();
            let keys: std::collections::BTreeSet<&String> =
                want_leaves.keys().chain(have.keys()).collect();
            for k in keys {
                let (a, b) = (have.get(k), want_leaves.get(k));
                if a != b {
                    let show = |v: Option<&String>| v.map_or("–".to_string(), |v| v.clone());
                    diffs.push(format!("{k}: {} → {}", show(a), show(b)));
                }
            }
            if m.seed != node.seed {
                diffs.push(format!("seed: {:?} → {:?}", m.seed, node.seed));
            }
            for (role, hash) in &node.inputs {
                if m.inputs.get(role) != Some(hash) {
                    diffs.push(format!("input `{role}` (recomputed upstream)"));
                }
            }
            if m.code_version != crate::plan::CODE_VERSION {
                diffs.push(format!(
                    "code {} → {}",
                    m.code_version,
                    crate::plan::CODE_VERSION
                ));
            }
            if diffs.is_empty() {
                diffs.push("the kind's version (its code changed)".to_string());
            }
            if best.as_ref().is_none_or(|(n, _, _)| diffs.len() < *n) {
                best = Some((diffs.len(), m.hash.clone(), diffs));
            }
        }
        match best {
            None => format!("no cached {} artifact", node.kind()),
            Some((n, hash, diffs)) => {
                let shown: Vec<&str> = diffs.iter().take(3).map(String::as_str).collect();
                let more = if n > 3 {
                    format!(" and {} more", n - 3)
                } else {
                    String::new()
                };
                format!("closest cached {}: {}{more}", &hash[..12], shown.join("; "))
            }
        }
    }

    /// Checks every file of a committed artifact against its manifest. A mismatch (an edited,
    /// truncated, added or removed file) is an input error naming the file.
    pub fn verify(&self, node: &Node) -> Result<Manifest> {
        verify_dir(&self.dir_of(node))
    }

    /// A fresh temporary folder for `node`, next to where it will be committed. A leftover of an
    /// interrupted run is removed first (safe: we hold the results lock).
    pub fn temp_dir(&self, node: &Node) -> Result<PathBuf> {
        let tmp = self
            .cache()
            .join(node.kind())
            .join(format!(".tmp-{}", node.hash));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).ctx(|| format!("removing stale {}", tmp.display()))?;
        }
        fs::create_dir_all(&tmp).ctx(|| format!("creating {}", tmp.display()))?;
        Ok(tmp)
    }

    /// Writes the manifest into `tmp` and renames it into place.
    pub fn commit(&self, node: &Node, tmp: &Path, wall_time_s: f64) -> Result<Manifest> {
        let mut files = BTreeMap::new();
        for name in artifact_files(tmp)? {
            files.insert(name.clone(), file_sha256(&tmp.join(&name))?);
        }
        let manifest = Manifest {
            kind: node.kind().to_string(),
            hash: node.hash.clone(),
            code_version: CODE_VERSION.to_string(),
            seed: node.seed,
            wall_time_s,
            digest_of: DigestOf::Data,
            digest: data_digest(tmp, &files)?,
            inputs: node.inputs.iter().cloned().collect(),
            files,
            config: toml::Value::try_from(&node.config).expect("stage configs serialise to TOML"),
        };
        let text = toml::to_string(&manifest).expect("manifests serialise");
        let path = tmp.join(MANIFEST);
        crate::artifact::fault_point();
        fs::write(&path, text).ctx(|| format!("writing {}", path.display()))?;
        crate::artifact::fault_point();
        let dest = self.dir_of(node);
        // Durable: every file of the artifact on the disk before the folder's name is, and
        // the rename itself after it (a power loss cannot leave an empty artifact that a
        // later run trusts).
        crate::artifact::sync_tree(tmp)?;
        fs::rename(tmp, &dest).ctx(|| format!("committing {}", dest.display()))?;
        crate::artifact::sync_dir(dest.parent().unwrap_or(Path::new(".")))?;
        Ok(manifest)
    }
}

/// [`Store::verify`] of the artifact folder `dir`: every file against its SHA-256, the
/// recorded digest against the files; the manifest returned names the data.
pub fn verify_dir(dir: &Path) -> Result<Manifest> {
    let mut manifest = read_manifest(dir)?;
    let hint = format!(
        "remove {} (or run `softq clean`) to recompute it",
        dir.display()
    );
    let present = artifact_files(dir)?;
    let listed: Vec<String> = manifest.files.keys().cloned().collect();
    if present != listed {
        return Err(InputError::at_path(
            dir,
            format!("artifact files {present:?} differ from the manifest's {listed:?}; {hint}"),
        )
        .into());
    }
    for (name, sha) in &manifest.files {
        let path = dir.join(name);
        if &file_sha256(&path)? != sha {
            return Err(InputError::at_path(
                &path,
                format!(
                    "artifact does not match its manifest digest (edited or truncated); {hint}"
                ),
            )
            .into());
        }
    }
    let data = data_digest(dir, &manifest.files)?;
    let recorded = match manifest.digest_of {
        DigestOf::Data => &data,
        DigestOf::Files => &files_digest(&manifest.files),
    };
    if *recorded != manifest.digest {
        return Err(InputError::at_path(
            &dir.join(MANIFEST),
            format!("manifest digest is inconsistent; {hint}"),
        )
        .into());
    }
    // An artifact from before logical digests is named by its data from here on.
    manifest.digest = data;
    manifest.digest_of = DigestOf::Data;
    Ok(manifest)
}

/// The result digests of the committed artifact in `dir`: its data digest (computed from its
/// files when its manifest predates logical digests) and the digest of its file bytes.
pub fn digests(dir: &Path) -> Result<Digests> {
    let manifest = read_manifest(dir)?;
    let data = match manifest.digest_of {
        DigestOf::Data => manifest.digest.clone(),
        DigestOf::Files => data_digest(dir, &manifest.files)?,
    };
    Ok(Digests {
        data: Some(data),
        files: Some(files_digest(&manifest.files)),
    })
}

/// Writes `manifest` as the manifest of the artifact folder `dir` (atomically and durably):
/// what `softq migrate` does with a verified manifest from before logical digests.
pub fn write_manifest(dir: &Path, manifest: &Manifest) -> Result<()> {
    let text = toml::to_string(manifest).expect("manifests serialise");
    crate::artifact::write_atomic(&dir.join(MANIFEST), text.as_bytes())
}

/// An exclusive lock on a results folder, held while a run writes into it.
pub struct Lock {
    _file: File,
}

impl Lock {
    /// The lock of one stage (`cache/<kind>/.lock-<hash>`), waited for: two cluster jobs that
    /// race to the same stage compute it once; the folder-wide lock is not taken.
    pub fn acquire_stage(store: &Store, node: &Node) -> Result<Lock> {
        Self::acquire_file(store, node, &format!(".lock-{}", node.hash))
    }

    /// The lock of one part of a stage (`cache/<kind>/.lock-<hash>-part<k>`), waited for like
    /// [`Lock::acquire_stage`]; parts of one stage run side by side.
    pub fn acquire_part(store: &Store, node: &Node, part: usize) -> Result<Lock> {
        Self::acquire_file(store, node, &format!(".lock-{}-part{part}", node.hash))
    }

    fn acquire_file(store: &Store, node: &Node, name: &str) -> Result<Lock> {
        let dir = store.cache().join(node.kind());
        fs::create_dir_all(&dir).ctx(|| format!("creating {}", dir.display()))?;
        let path = dir.join(name);
        let file = File::create(&path).ctx(|| format!("creating {}", path.display()))?;
        file.lock()
            .map_err(|e| Error::io(format!("locking {}", path.display()), e))?;
        Ok(Lock { _file: file })
    }

    pub fn acquire(results: &Path) -> Result<Lock> {
        fs::create_dir_all(results).ctx(|| format!("creating {}", results.display()))?;
        let path = results.join(".lock");
        let file = File::create(&path).ctx(|| format!("creating {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => Ok(Lock { _file: file }),
            Err(fs::TryLockError::WouldBlock) => Err(InputError::at_path(
                results,
                "results folder is locked by another softq run, expected it to be free (wait for that run or pick another --results)",
            )
            .into()),
            Err(fs::TryLockError::Error(e)) => Err(Error::io(format!("locking {}", path.display()), e)),
        }
    }
}

/// Dotted leaf paths of a TOML value with their values as TOML text.
fn leaves(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaves(&key, v, out);
            }
        }
        other => {
            out.insert(prefix.to_string(), other.to_string());
        }
    }
}
