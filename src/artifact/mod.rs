//! Leaf layer: the files a stage leaves behind. Column tables ([`Frame`], Parquet + CSV), tensor
//! files ([`tensors`]), atomic writes, SHA-256 of files, the digest of what they hold
//! ([`digest`]), and the manifest every artifact folder carries. Domain code
//! (`nn`, `rl`, `surrogate`) saves through here; the runner's store builds on it. Imports
//! nothing of softq but [`crate::error`].

pub mod digest;
mod frame;
pub mod tensors;

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

pub use frame::{sig4, Frame, Values};

use crate::error::{IoContext, Result};

/// The manifest's file name in every artifact folder.
pub const MANIFEST: &str = "manifest.toml";

/// What `manifest.toml` records about one artifact.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    pub kind: String,
    pub hash: String,
    pub code_version: String,
    pub seed: Option<u64>,
    /// Wall time of the stage in seconds (not part of any digest).
    pub wall_time_s: f64,
    /// What `digest` names: the data ([`digest::data_digest`]), or, in a manifest written
    /// before logical digests (which has no such key), the files' bytes
    /// ([`digest::files_digest`]).
    #[serde(default)]
    pub digest_of: DigestOf,
    /// The stage's result digest. Measurements (`timing.*`, `timing_*`: wall times), which
    /// differ between runs of the same result, are left out; they are still verified against
    /// their own SHA-256.
    pub digest: String,
    pub inputs: BTreeMap<String, String>,
    /// SHA-256 of every artifact file.
    pub files: BTreeMap<String, String>,
    /// The stage's resolved config.
    pub config: toml::Value,
}

/// What a manifest's `digest` is a digest of.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum DigestOf {
    /// The bytes of every file (manifests written before logical digests).
    #[default]
    Files,
    /// What the files hold: tables, tensors and descriptions by value, other files by bytes.
    Data,
}

/// Lower-case hex of a byte string.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

pub fn file_sha256(path: &Path) -> Result<String> {
    let mut file = File::open(path).ctx(|| format!("opening {}", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = file
            .read(&mut buf)
            .ctx(|| format!("reading {}", path.display()))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

/// Whether an artifact file is a measurement rather than a result (left out of the digest).
pub fn is_measurement(name: &str) -> bool {
    name.starts_with("timing.") || name.starts_with("timing_")
}

/// Testing aid for the fault-injection test (`tests/faults.rs`): with `SOFTQ_FAULT_AT=k` the
/// process aborts — no unwinding, no cleanup, as `kill -9` would — at the k-th fault point it
/// passes: inside atomic writes, between the files of a table, before a stage's commit.
/// Without the variable this is one relaxed load.
pub fn fault_point() {
    use std::sync::atomic::Ordering;
    static AT: std::sync::OnceLock<Option<usize>> = std::sync::OnceLock::new();
    let at = *AT.get_or_init(|| {
        std::env::var("SOFTQ_FAULT_AT")
            .ok()
            .and_then(|v| v.parse().ok())
    });
    if let Some(k) = at {
        if FAULT_POINTS.fetch_add(1, Ordering::SeqCst) + 1 == k {
            std::process::abort();
        }
    }
}

static FAULT_POINTS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Fault points passed so far (counted only under `SOFTQ_FAULT_AT`).
pub fn fault_points_passed() -> usize {
    FAULT_POINTS.load(std::sync::atomic::Ordering::SeqCst)
}

/// Writes a file atomically and durably: see [`write_atomic_with`].
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |tmp| {
        use std::io::Write as _;
        let mut file = File::create(tmp).ctx(|| format!("creating {}", tmp.display()))?;
        file.write_all(bytes)
            .ctx(|| format!("writing {}", tmp.display()))
    })
}

/// The one way softq writes a file: `write` fills a temporary file in the same folder
/// (`<stem>.tmp.<ext>`, so writers that pick a format by extension still can), its data is
/// flushed to the disk (`sync_all`), it is renamed over `path`, and the folder is synced so
/// the rename itself survives a power loss. A failed write leaves nothing behind.
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(parent) = parent {
        fs::create_dir_all(parent).ctx(|| format!("creating {}", parent.display()))?;
    }
    let tmp = temporary(path);
    let written = write(&tmp).and_then(|()| sync_file(&tmp));
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    fault_point();
    fs::rename(&tmp, path).ctx(|| format!("renaming {}", tmp.display()))?;
    sync_dir(parent.unwrap_or(Path::new(".")))
}

/// The temporary file [`write_atomic_with`] writes before the rename.
fn temporary(path: &Path) -> std::path::PathBuf {
    match path.extension() {
        Some(ext) => path.with_extension(format!("tmp.{}", ext.to_string_lossy())),
        None => path.with_extension("tmp"),
    }
}

/// Flushes a file's data and metadata to the disk.
pub fn sync_file(path: &Path) -> Result<()> {
    File::open(path)
        .and_then(|f| f.sync_all())
        .ctx(|| format!("syncing {}", path.display()))
}

/// Flushes a folder's entries (a rename into it, a file created in it) to the disk.
pub fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .ctx(|| format!("syncing {}", dir.display()))
}

/// Syncs every file under `dir`, then every folder, deepest first (before `dir` is renamed
/// into place: its contents are on the disk when its name is).
pub fn sync_tree(dir: &Path) -> Result<()> {
    let entries = fs::read_dir(dir).ctx(|| format!("reading {}", dir.display()))?;
    for entry in entries {
        let path = entry.ctx(|| format!("reading {}", dir.display()))?.path();
        if path.is_dir() {
            sync_tree(&path)?;
        } else {
            sync_file(&path)?;
        }
    }
    sync_dir(dir)
}

/// The TOML file `path` as a `T`; an error naming the file when it cannot be read, or says
/// it is not `what` (e.g. "an agent state") when it does not parse.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text = fs::read_to_string(path).ctx(|| format!("reading {}", path.display()))?;
    toml::from_str(&text)
        .map_err(|e| crate::error::InputError::at_path(path, format!("not {what}: {e}")).into())
}

/// Checkpoint folders of long stages (`cache/<kind>/.ckpt-<hash>`): each save is written to
/// `<dir>.new`, complete once its marker file (written last) exists, then swapped for `dir`;
/// a kill between the two steps leaves the complete `.new`, which [`checkpoint::latest`] finds.
///
/// Every resumable stage saves through [`checkpoint::save`] and restores through
/// [`checkpoint::load`]: its files, then a marker TOML of its loop's state written last (a
/// folder with the marker is complete), random stream positions as decimal text
/// ([`checkpoint::positions`]). `train` saves its agent, replay and loop every N episodes,
/// `fit` its model, optimiser and sample order every N epochs, `collect` each block of
/// finished sequences once.
pub mod checkpoint {
    use std::fs;
    use std::path::{Path, PathBuf};

    use serde::de::DeserializeOwned;
    use serde::Serialize;

    use crate::error::{IoContext, Result};

    /// One save of `dir`: `write` fills an empty staging folder, the marker (`state` as TOML)
    /// goes in last, then the staged save replaces `dir`.
    pub fn save<T: Serialize>(
        dir: &Path,
        marker: &str,
        state: &T,
        write: impl FnOnce(&Path) -> Result<()>,
    ) -> Result<()> {
        let new = begin(dir)?;
        write(&new)?;
        let text = toml::to_string(state).expect("checkpoint state serialises");
        super::write_atomic(&new.join(marker), text.as_bytes())?;
        finish(dir)
    }

    /// The newest complete save of `dir` (see [`latest`]) and its marker's state; `None`
    /// when there is none.
    pub fn load<T: DeserializeOwned>(dir: &Path, marker: &str) -> Result<Option<(PathBuf, T)>> {
        let Some(dir) = latest(dir, marker) else {
            return Ok(None);
        };
        let state = super::read_toml(&dir.join(marker), "a checkpoint")?;
        Ok(Some((dir, state)))
    }

    /// Random stream positions (`u128`) as a checkpoint's TOML keeps them, decimal strings (a
    /// TOML integer is an `i64`): `#[serde(with = "checkpoint::positions")]`.
    pub mod positions {
        use serde::{Deserialize, Deserializer, Serializer};

        pub fn serialize<S: Serializer, const N: usize>(
            p: &[u128; N],
            s: S,
        ) -> Result<S::Ok, S::Error> {
            s.collect_seq(p.iter().map(|x| x.to_string()))
        }

        pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
            d: D,
        ) -> Result<[u128; N], D::Error> {
            let texts = Vec::<String>::deserialize(d)?;
            let n = texts.len();
            let parsed = texts
                .iter()
                .map(|t| t.parse::<u128>())
                .collect::<Result<Vec<_>, _>>()
                .map_err(|_| serde::de::Error::custom("stream position is not a number"))?;
            parsed.try_into().map_err(|_| {
                serde::de::Error::custom(format!("expected {N} stream positions, found {n}"))
            })
        }
    }

    fn staging(dir: &Path) -> PathBuf {
        dir.with_extension("new")
    }

    /// An empty staging folder for the next save of `dir`.
    pub fn begin(dir: &Path) -> Result<PathBuf> {
        let new = staging(dir);
        if new.exists() {
            fs::remove_dir_all(&new).ctx(|| format!("removing {}", new.display()))?;
        }
        fs::create_dir_all(&new).ctx(|| format!("creating {}", new.display()))?;
        Ok(new)
    }

    /// Makes the staged save the checkpoint (its files on the disk before its name is).
    pub fn finish(dir: &Path) -> Result<()> {
        let new = staging(dir);
        super::sync_tree(&new)?;
        if dir.exists() {
            fs::remove_dir_all(dir).ctx(|| format!("removing {}", dir.display()))?;
        }
        super::fault_point();
        fs::rename(&new, dir).ctx(|| format!("renaming {}", new.display()))?;
        super::sync_dir(dir.parent().unwrap_or(Path::new(".")))
    }

    /// The newest complete save: `dir`, or the staged one when a kill fell between
    /// removing `dir` and the rename.
    pub fn latest(dir: &Path, marker: &str) -> Option<PathBuf> {
        [dir.to_path_buf(), staging(dir)]
            .into_iter()
            .find(|d| d.join(marker).is_file())
    }

    /// Removes every trace of `dir` (a committed stage's spent checkpoint).
    pub fn remove(dir: &Path) {
        for d in [dir.to_path_buf(), staging(dir)] {
            if d.exists() {
                let _ = fs::remove_dir_all(&d);
            }
        }
    }
}
