//! Named F32 tensors in a `.safetensors` file, through the `safetensors` crate (the format's
//! reference implementation: it checks the header's size, every shape's product, dtype sizes
//! and that the tensors' byte ranges cover the data exactly, without overlap or gaps).
//!
//! Files a user hands us from PyTorch are checked here too: a dtype other than F32 is an
//! error naming the tensor, as is any fault the crate finds.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::{InputError, IoContext, Result};

/// Tensors by name: (shape, values in row-major order).
pub type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// A tensor file's contents: its tensors and its string metadata (`__metadata__`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TensorFile {
    pub tensors: Tensors,
    pub metadata: BTreeMap<String, String>,
}

/// A header larger than this is refused before it is parsed (a file from elsewhere may claim
/// any length; ours are a few kB).
const MAX_HEADER: usize = 100 << 20;

/// The safetensors bytes of `tensors` (written in name order) with `metadata`.
pub fn to_bytes(tensors: &Tensors, metadata: &BTreeMap<String, String>) -> Vec<u8> {
    let bytes: Vec<(&String, Vec<u8>)> = tensors
        .iter()
        .map(|(name, (_, data))| (name, data.iter().flat_map(|v| v.to_le_bytes()).collect()))
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, (shape, _)), (_, b))| {
            let view = TensorView::new(Dtype::F32, shape.clone(), b)
                .expect("a tensor's values fill its shape");
            (name.clone(), view)
        });
    let info = (!metadata.is_empty()).then(|| {
        metadata
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect::<HashMap<_, _>>()
    });
    safetensors::serialize(views, info).expect("F32 tensors serialise")
}

/// Writes `tensors` and `metadata` to `path` atomically and durably.
pub fn write(path: &Path, tensors: &Tensors, metadata: &BTreeMap<String, String>) -> Result<()> {
    super::write_atomic(path, &to_bytes(tensors, metadata))
}

/// The contents of the tensor file `path`.
pub fn read(path: &Path) -> Result<TensorFile> {
    let bytes = std::fs::read(path).ctx(|| format!("reading {}", path.display()))?;
    Ok(parse(&bytes, path)?)
}

/// Parses safetensors bytes (F32 tensors only); `what` names the source in errors.
pub fn parse(bytes: &[u8], what: &Path) -> std::result::Result<TensorFile, InputError> {
    let bad = |m: String| InputError::at_path(what, format!("not a valid safetensors file: {m}"));
    if let Some(len) = bytes.get(..8) {
        let n = u64::from_le_bytes(len.try_into().expect("8 bytes"));
        if n > MAX_HEADER as u64 {
            return Err(bad(format!(
                "header of {n} bytes, expected at most {MAX_HEADER}"
            )));
        }
    }
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
    let file = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
    let mut out = TensorFile {
        metadata: meta
            .metadata()
            .iter()
            .flatten()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect(),
        ..TensorFile::default()
    };
    for (name, view) in file.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(bad(format!(
                "tensor `{name}` has dtype {:?}, expected F32",
                view.dtype()
            )));
        }
        let values = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
            .collect();
        out.tensors.insert(name, (view.shape().to_vec(), values));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> (Tensors, BTreeMap<String, String>) {
        let mut t = Tensors::new();
        t.insert("b".into(), (vec![2], vec![1.5, -0.0]));
        t.insert(
            "a.weight".into(),
            (vec![2, 3], (0..6).map(|i| i as f32).collect()),
        );
        t.insert("empty".into(), (vec![0, 4], vec![]));
        let meta = BTreeMap::from([("format".to_string(), "pt".to_string())]);
        (t, meta)
    }

    #[test]
    fn round_trip_keeps_tensors_and_metadata() {
        let (t, meta) = sample();
        let bytes = to_bytes(&t, &meta);
        let back = parse(&bytes, Path::new("x.safetensors")).unwrap();
        assert_eq!(back.tensors, t);
        assert_eq!(back.metadata, meta);
        // Bits, not values: -0 stays -0.
        assert_eq!(back.tensors["b"].1[1].to_bits(), (-0.0f32).to_bits());
    }

    #[test]
    fn damaged_files_are_refused_with_the_reason() {
        let (t, meta) = sample();
        let bytes = to_bytes(&t, &meta);
        let what = Path::new("x.safetensors");
        let msg = |b: &[u8]| parse(b, what).unwrap_err().to_string();
        assert!(msg(&bytes[..bytes.len() - 4]).contains("not a valid safetensors file"));
        assert!(msg(&[1, 2, 3]).contains("not a valid safetensors file"));
        // A header that claims more than any file of ours needs.
        let mut huge = bytes.clone();
        huge[..8].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
        assert!(msg(&huge).contains("expected at most"), "{}", msg(&huge));
        // Another dtype, named.
        let b16 = [0u8; 4];
        let view = TensorView::new(Dtype::F16, vec![2], &b16).unwrap();
        let other = safetensors::serialize([("h", view)], None).unwrap();
        assert!(
            msg(&other).contains("tensor `h` has dtype F16, expected F32"),
            "{}",
            msg(&other)
        );
        // A shape whose product overflows, written by hand.
        let header =
            br#"{"x":{"dtype":"F32","shape":[4294967296,4294967296,16],"data_offsets":[0,0]}}"#;
        let mut forged = (header.len() as u64).to_le_bytes().to_vec();
        forged.extend_from_slice(header);
        assert!(msg(&forged).contains("not a valid safetensors file"));
        // Overlapping ranges.
        let header = br#"{"x":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"y":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#;
        let mut overlap = (header.len() as u64).to_le_bytes().to_vec();
        overlap.extend_from_slice(header);
        overlap.extend_from_slice(&[0; 4]);
        assert!(msg(&overlap).contains("not a valid safetensors file"));
    }
}
