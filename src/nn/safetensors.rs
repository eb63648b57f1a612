//! Save and load any [`Module`] as a `.safetensors` file with PyTorch's tensor names and
//! layouts (F32, little-endian), so `safetensors.torch.load_file` gives a state dict for the
//! equivalent PyTorch module, and a file written by PyTorch loads back.
//!
//! Format: an 8-byte little-endian header length N, N bytes of JSON
//! `{"<name>": {"dtype": "F32", "shape": [...], "data_offsets": [begin, end]}, ...}` (padded with
//! spaces to a multiple of 8), then the tensors' bytes. We write tensors in name order.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{json, Map, Value};

use super::Module;
use crate::error::{Error, InputError, IoContext, Result};

/// The parameters of `module` as tensors in PyTorch's names and layouts.
pub fn tensors_of(module: &mut dyn Module) -> Tensors {
    let mut tensors = Tensors::new();
    for (name, p) in module.params() {
        tensors.insert(name, (p.torch_shape(), p.torch_data()));
    }
    tensors
}

/// Serialises every parameter of `module`, plus string metadata.
pub fn to_bytes(module: &mut dyn Module, metadata: &BTreeMap<String, String>) -> Vec<u8> {
    tensors_to_bytes(&tensors_of(module), metadata)
}

/// Serialises named tensors (in name order), plus string metadata.
pub fn tensors_to_bytes(tensors: &Tensors, metadata: &BTreeMap<String, String>) -> Vec<u8> {
    let mut header = Map::new();
    if !metadata.is_empty() {
        header.insert("__metadata__".into(), json!(metadata));
    }
    let mut offset = 0usize;
    for (name, (shape, data)) in tensors {
        let end = offset + 4 * data.len();
        header.insert(
            name.clone(),
            json!({"dtype": "F32", "shape": shape, "data_offsets": [offset, end]}),
        );
        offset = end;
    }
    let mut text = serde_json::to_string(&Value::Object(header)).expect("json");
    while !text.len().is_multiple_of(8) {
        text.push(' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + offset);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    for (_, data) in tensors.values() {
        for v in data {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Writes `module` to `path` atomically.
pub fn save(
    path: &Path,
    module: &mut dyn Module,
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    crate::artifact::write_atomic(path, &to_bytes(module, metadata))
}

/// The tensors of a safetensors file: name → (shape, values in row-major order).
pub type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Writes `tensors` to `path` (atomically, no metadata).
pub fn write(path: &Path, tensors: &Tensors) -> Result<()> {
    crate::artifact::write_atomic(path, &tensors_to_bytes(tensors, &BTreeMap::new()))
}

/// The tensors of the file `path`.
pub fn read(path: &Path) -> Result<Tensors> {
    let bytes = std::fs::read(path).ctx(|| format!("reading {}", path.display()))?;
    Ok(parse(&bytes, path)?)
}

/// Parses safetensors bytes (F32 tensors only); `what` names the source in errors.
pub fn parse(bytes: &[u8], what: &Path) -> std::result::Result<Tensors, InputError> {
    let bad = |m: String| InputError::at_path(what, format!("not a valid safetensors file: {m}"));
    if bytes.len() < 8 {
        return Err(bad("shorter than its 8-byte header length".into()));
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let body = 8usize
        .checked_add(n)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| bad(format!("header of {n} bytes runs past the end")))?;
    let header: Value = serde_json::from_slice(&bytes[8..body])
        .map_err(|e| bad(format!("header is not JSON ({e})")))?;
    let Value::Object(map) = header else {
        return Err(bad("header is not a JSON object".into()));
    };
    let data = &bytes[body..];
    let mut out = Tensors::new();
    for (name, entry) in map {
        if name == "__metadata__" {
            continue;
        }
        let dtype = entry.get("dtype").and_then(Value::as_str);
        if dtype != Some("F32") {
            return Err(bad(format!(
                "tensor `{name}` has dtype {dtype:?}, expected F32"
            )));
        }
        let shape =
            numbers(&entry, "shape").ok_or_else(|| bad(format!("tensor `{name}` has no shape")))?;
        let offsets = numbers(&entry, "data_offsets").unwrap_or_default();
        let [begin, end] = offsets[..] else {
            return Err(bad(format!("tensor `{name}` has no data_offsets")));
        };
        let count: usize = shape.iter().product();
        if end < begin || end > data.len() || end - begin != 4 * count {
            return Err(bad(format!(
                "tensor `{name}`: offsets do not fit its shape"
            )));
        }
        let values = data[begin..end]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes")))
            .collect();
        out.insert(name, (shape, values));
    }
    Ok(out)
}

/// The array of whole numbers under `key` of a header entry.
fn numbers(entry: &Value, key: &str) -> Option<Vec<usize>> {
    entry.get(key).and_then(Value::as_array).map(|a| {
        a.iter()
            .filter_map(Value::as_u64)
            .map(|v| v as usize)
            .collect()
    })
}

/// Reads `path` into `module`: every parameter must be present with its PyTorch shape.
pub fn load(path: &Path, module: &mut dyn Module) -> Result<()> {
    load_tensors(&read(path)?, module, path).map_err(Error::from)
}

/// Copies `tensors` into `module`'s parameters by name.
pub fn load_tensors(
    tensors: &Tensors,
    module: &mut dyn Module,
    what: &Path,
) -> std::result::Result<(), InputError> {
    for (name, p) in module.params() {
        let Some((shape, values)) = tensors.get(&name) else {
            return Err(InputError::at_path(
                what,
                format!("tensor `{name}` is missing, expected every parameter of the network"),
            ));
        };
        if *shape != p.torch_shape() {
            return Err(InputError::at_path(
                what,
                format!(
                    "tensor `{name}` has shape {shape:?}, expected {:?}",
                    p.torch_shape()
                ),
            ));
        }
        p.set_torch_data(values);
    }
    Ok(())
}
