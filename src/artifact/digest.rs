//! What a stage's result digest names: the data, not its encoding.
//!
//! Each file of an artifact enters the digest through what it holds:
//! - a table (`.parquet`): its column names, types, row order and the bit patterns of its
//!   values, whatever the writer's row groups, pages or statistics; the `.csv` beside it (the
//!   same table as text) is not hashed a second time;
//! - a tensor file (`.safetensors`): names, dtypes, shapes, bits and its metadata;
//! - a description (`.toml`): its parsed values (key order, spacing and float spelling aside);
//! - any other file: its bytes.
//!
//! So an encoder upgrade that changes bytes but no value leaves every digest alone, and a
//! changed digest under an unchanged stage hash means a changed result ("bump `VERSION`").
//! Every file's SHA-256 stays in the manifest for integrity: a damaged file is still refused.
//!
//! Artifacts written before logical digests recorded the older digest of file bytes
//! ([`files_digest`]); a reference may still name a stage that way, and comparisons fall back
//! to it where one side has nothing else (see [`Digests::same`]).

use std::collections::BTreeMap;
use std::path::Path;

use sha2::{Digest as _, Sha256};

use super::tensors::TensorFile;
use super::{hex, is_measurement, Frame, Values};
use crate::error::Result;

/// A running SHA-256 with length-prefixed fields (so no two encodings collide by concatenation).
struct Hasher(Sha256);

impl Hasher {
    fn new(domain: &str) -> Hasher {
        let mut h = Hasher(Sha256::new());
        h.bytes(domain.as_bytes());
        h
    }
    fn u64(&mut self, x: u64) {
        self.0.update(x.to_le_bytes());
    }
    fn tag(&mut self, t: u8) {
        self.0.update([t]);
    }
    fn bytes(&mut self, b: &[u8]) {
        self.u64(b.len() as u64);
        self.0.update(b);
    }
    fn finish(self) -> String {
        hex(&self.0.finalize())
    }
}

/// The digest of a table: column count, then each column's name, type, row count and values
/// (an `f64` by its bit pattern, a string by its bytes), in column and row order.
pub fn table_digest(frame: &Frame) -> String {
    let mut h = Hasher::new("softq table");
    h.u64(frame.columns.len() as u64);
    for (name, values) in &frame.columns {
        h.bytes(name.as_bytes());
        match values {
            Values::F64(v) => {
                h.tag(b'f');
                h.u64(v.len() as u64);
                for x in v {
                    h.0.update(x.to_bits().to_le_bytes());
                }
            }
            Values::Str(v) => {
                h.tag(b's');
                h.u64(v.len() as u64);
                for s in v {
                    h.bytes(s.as_bytes());
                }
            }
        }
    }
    h.finish()
}

/// The digest of a tensor file's contents: its metadata (sorted), then each tensor (in name
/// order) by name, dtype, shape and the little-endian bytes of its values.
pub fn tensors_digest(file: &TensorFile) -> String {
    let mut h = Hasher::new("softq tensors");
    h.u64(file.metadata.len() as u64);
    for (k, v) in &file.metadata {
        h.bytes(k.as_bytes());
        h.bytes(v.as_bytes());
    }
    h.u64(file.tensors.len() as u64);
    for (name, (shape, data)) in &file.tensors {
        h.bytes(name.as_bytes());
        h.bytes(b"F32");
        h.u64(shape.len() as u64);
        for &d in shape {
            h.u64(d as u64);
        }
        h.u64(4 * data.len() as u64);
        for x in data {
            h.0.update(x.to_le_bytes());
        }
    }
    h.finish()
}

/// The digest of a parsed TOML value: type tags, strings by their bytes, numbers by their
/// bits, tables by sorted key.
pub fn toml_digest(value: &toml::Value) -> String {
    fn walk(h: &mut Hasher, v: &toml::Value) {
        match v {
            toml::Value::String(s) => {
                h.tag(b's');
                h.bytes(s.as_bytes());
            }
            toml::Value::Integer(i) => {
                h.tag(b'i');
                h.0.update(i.to_le_bytes());
            }
            toml::Value::Float(x) => {
                h.tag(b'f');
                h.0.update(x.to_bits().to_le_bytes());
            }
            toml::Value::Boolean(b) => {
                h.tag(b'b');
                h.tag(*b as u8);
            }
            toml::Value::Datetime(d) => {
                h.tag(b'd');
                h.bytes(d.to_string().as_bytes());
            }
            toml::Value::Array(a) => {
                h.tag(b'a');
                h.u64(a.len() as u64);
                for x in a {
                    walk(h, x);
                }
            }
            toml::Value::Table(t) => {
                h.tag(b't');
                h.u64(t.len() as u64);
                let sorted: BTreeMap<&String, &toml::Value> = t.iter().collect();
                for (k, x) in sorted {
                    h.bytes(k.as_bytes());
                    walk(h, x);
                }
            }
        }
    }
    let mut h = Hasher::new("softq toml");
    walk(&mut h, value);
    h.finish()
}

/// What one artifact file contributes to its stage's digest (`<how>:<hex>`), or `None` when
/// it contributes nothing: a measurement, or the CSV twin of a Parquet table in `names`.
/// `sha256` is the file's integrity hash, the digest of a file read as bytes.
pub fn file_digest(
    dir: &Path,
    name: &str,
    sha256: &str,
    names: &dyn Fn(&str) -> bool,
) -> Result<Option<String>> {
    if is_measurement(name) {
        return Ok(None);
    }
    let path = dir.join(name);
    let ext = Path::new(name).extension().and_then(|e| e.to_str());
    Ok(Some(match ext {
        Some("csv") if names(&name.replace(".csv", ".parquet")) => return Ok(None),
        Some("parquet") => format!("table:{}", table_digest(&Frame::read_parquet(&path)?)),
        Some("safetensors") => format!("tensors:{}", tensors_digest(&super::tensors::read(&path)?)),
        Some("toml") => {
            let value: toml::Value = super::read_toml(&path, "a TOML description")?;
            format!("toml:{}", toml_digest(&value))
        }
        _ => format!("bytes:{sha256}"),
    }))
}

/// The stage digest of the artifact in `dir` whose files (name → SHA-256) are `files`:
/// SHA-256 over the sorted `name\0<how>:<hex>\n` lines of [`file_digest`].
pub fn data_digest(dir: &Path, files: &BTreeMap<String, String>) -> Result<String> {
    let has = |n: &str| files.contains_key(n);
    let mut h = Sha256::new();
    for (name, sha) in files {
        if let Some(d) = file_digest(dir, name, sha, &has)? {
            h.update(name.as_bytes());
            h.update([0]);
            h.update(d.as_bytes());
            h.update(b"\n");
        }
    }
    Ok(hex(&h.finalize()))
}

/// The digest of file bytes that artifacts recorded before logical digests: SHA-256 over the
/// sorted `name\0file-sha256\n` lines of every file but measurements.
pub fn files_digest(files: &BTreeMap<String, String>) -> String {
    let mut h = Sha256::new();
    for (name, sha) in files.iter().filter(|(n, _)| !is_measurement(n)) {
        h.update(name.as_bytes());
        h.update([0]);
        h.update(sha.as_bytes());
        h.update(b"\n");
    }
    hex(&h.finalize())
}

/// A stage's result as a reference records it: its data digest, and the digest of its file
/// bytes (all a reference written before logical digests has).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Digests {
    pub data: Option<String>,
    pub files: Option<String>,
}

impl Digests {
    /// Whether two records name the same result: by data where both have a data digest; else
    /// equal file bytes are the same result, but unequal ones prove nothing (another writer
    /// may have written the same values): `None`, as when the records share neither digest.
    pub fn same(&self, other: &Digests) -> Option<bool> {
        match (&self.data, &other.data, &self.files, &other.files) {
            (Some(a), Some(b), _, _) => Some(a == b),
            (_, _, Some(a), Some(b)) if a == b => Some(true),
            _ => None,
        }
    }

    /// The digest shown for this record: the data digest, else the file digest marked as such.
    pub fn shown(&self) -> String {
        match (&self.data, &self.files) {
            (Some(d), _) => d.clone(),
            (None, Some(f)) => format!("files:{f}"),
            (None, None) => String::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(x: Vec<f64>, s: Vec<&str>) -> Frame {
        let mut f = Frame::new();
        f.push_f64("x", x);
        f.push("s", Values::Str(s.into_iter().map(String::from).collect()));
        f
    }

    #[test]
    fn a_table_digest_changes_with_any_value_name_or_order() {
        let base = table_digest(&frame(vec![1.0, 2.0], vec!["a", "b"]));
        assert_eq!(base, table_digest(&frame(vec![1.0, 2.0], vec!["a", "b"])));
        let changed = [
            frame(vec![1.0, 2.0000000000000004], vec!["a", "b"]),
            frame(vec![2.0, 1.0], vec!["b", "a"]),
            frame(vec![1.0, 2.0], vec!["a", "c"]),
            frame(vec![-0.0 + 1.0, 2.0], vec!["ab", ""]),
        ];
        for f in &changed {
            assert_ne!(table_digest(f), base, "{f:?}");
        }
        let mut renamed = frame(vec![1.0, 2.0], vec!["a", "b"]);
        renamed.columns[0].0 = "y".into();
        assert_ne!(table_digest(&renamed), base);
        // -0 and 0 are different bits; so are two NaN payloads.
        assert_ne!(
            table_digest(&frame(vec![0.0], vec!["a"])),
            table_digest(&frame(vec![-0.0], vec!["a"]))
        );
        // A string column and a number column of the same text are different tables.
        let mut as_text = Frame::new();
        as_text.push("x", Values::Str(vec!["1".into()]));
        let mut as_number = Frame::new();
        as_number.push_f64("x", vec![1.0]);
        assert_ne!(table_digest(&as_text), table_digest(&as_number));
    }

    #[test]
    fn a_toml_digest_is_of_values_not_spelling() {
        let a: toml::Value = toml::from_str("b = 1.50\na = [1, 'x']\n[t]\nz = true\n").unwrap();
        let b: toml::Value =
            toml::from_str("a = [ 1, \"x\" ]  # same\nb = 1.5\nt = { z = true }\n").unwrap();
        assert_eq!(toml_digest(&a), toml_digest(&b));
        for other in [
            "b = 1.5000001\na = [1, 'x']\nt = { z = true }",
            "b = 1.5\na = ['x', 1]\nt = { z = true }",
            "b = 1.5\na = [1, 'x']\nt = { z = false }",
            "b = 1\na = [1, 'x']\nt = { z = true }",
        ] {
            let c: toml::Value = toml::from_str(other).unwrap();
            assert_ne!(toml_digest(&a), toml_digest(&c), "{other}");
        }
    }

    #[test]
    fn comparisons_prefer_data_and_fall_back_to_equal_bytes() {
        let d = |data: Option<&str>, files: Option<&str>| Digests {
            data: data.map(String::from),
            files: files.map(String::from),
        };
        // Same data, different bytes (another encoder): the same result.
        assert_eq!(
            d(Some("a"), Some("x")).same(&d(Some("a"), Some("y"))),
            Some(true)
        );
        assert_eq!(
            d(Some("a"), Some("x")).same(&d(Some("b"), Some("x"))),
            Some(false)
        );
        // A reference from before logical digests: the same bytes are the same result; other
        // bytes may be another writer's, so they decide nothing.
        assert_eq!(
            d(None, Some("x")).same(&d(Some("a"), Some("x"))),
            Some(true)
        );
        assert_eq!(d(None, Some("x")).same(&d(Some("a"), Some("y"))), None);
        assert_eq!(d(Some("a"), None).same(&d(None, Some("x"))), None);
    }
}
