//! Save and load any [`Module`] as a `.safetensors` file with PyTorch's tensor names and
//! layouts (F32, little-endian), so `safetensors.torch.load_file` gives a state dict for the
//! equivalent PyTorch module, and a file written by PyTorch loads back. The file format itself
//! (through the `safetensors` crate) is [`crate::artifact::tensors`].

use std::collections::BTreeMap;
use std::path::Path;

use super::Module;
pub use crate::artifact::tensors::{parse, Tensors};
use crate::error::{Error, InputError, Result};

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
    crate::artifact::tensors::to_bytes(&tensors_of(module), metadata)
}

/// Writes `module` to `path` atomically.
pub fn save(
    path: &Path,
    module: &mut dyn Module,
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    crate::artifact::write_atomic(path, &to_bytes(module, metadata))
}

/// Writes `tensors` to `path` (atomically, no metadata).
pub fn write(path: &Path, tensors: &Tensors) -> Result<()> {
    crate::artifact::tensors::write(path, tensors, &BTreeMap::new())
}

/// The tensors of the file `path` (its metadata aside).
pub fn read(path: &Path) -> Result<Tensors> {
    Ok(crate::artifact::tensors::read(path)?.tensors)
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
