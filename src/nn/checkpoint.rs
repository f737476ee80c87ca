//! Parameters saved and loaded as safetensors under their registry names, so a checkpoint
//! opens from Python (`safetensors.torch.load_file`). Writes are atomic: a temporary file in
//! the same folder, flushed, then renamed over the target.

use super::params::Params;
use crate::error::{Error, Result};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::path::Path;

impl Params {
    /// Writes every parameter (f32, little-endian) to `path`.
    pub fn save(&self, path: &Path) -> Result<()> {
        let io = |what: &str, e: std::io::Error| {
            Error::Invalid(format!("{what} {}: {e}", path.display()))
        };
        let mut values = Vec::new();
        for t in self.group.params() {
            values.push((t.name().to_string(), t.shape().to_vec(), t.to_vec()?));
        }
        let views: Vec<(String, TensorView<'_>)> = values
            .iter()
            .map(|(n, s, v)| {
                TensorView::new(Dtype::F32, s.clone(), bytemuck::cast_slice(v))
                    .map(|view| (n.clone(), view))
                    .map_err(|e| Error::Invalid(format!("checkpoint tensor `{n}`: {e}")))
            })
            .collect::<Result<_>>()?;
        let bytes = safetensors::tensor::serialize(views, &None)
            .map_err(|e| Error::Invalid(format!("serialising the checkpoint: {e}")))?;
        crate::files::write_atomic(path, &bytes).map_err(|e| io("writing", e))
    }

    /// Reads every parameter from `path`; names, dtypes and shapes must match exactly.
    pub fn load(&self, path: &Path) -> Result<()> {
        let bytes = std::fs::read(path)
            .map_err(|e| Error::Invalid(format!("reading checkpoint {}: {e}", path.display())))?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| {
            Error::Invalid(format!(
                "checkpoint {} is not a valid safetensors file ({e}); was it truncated?",
                path.display()
            ))
        })?;
        let ours: std::collections::HashSet<&str> =
            self.group.params().iter().map(|t| t.name()).collect();
        let extra: Vec<&String> = st
            .names()
            .into_iter()
            .filter(|n| !ours.contains(n.as_str()))
            .collect();
        if !extra.is_empty() {
            return Err(Error::Invalid(format!(
                "checkpoint {} has tensors this model does not: {extra:?} (a different configuration?)",
                path.display()
            )));
        }
        for t in self.group.params() {
            let v = st.tensor(t.name()).map_err(|_| {
                Error::Invalid(format!(
                    "checkpoint {} lacks `{}` (a different configuration?)",
                    path.display(),
                    t.name()
                ))
            })?;
            if v.dtype() != Dtype::F32 || v.shape() != t.shape() {
                return Err(Error::Invalid(format!(
                    "checkpoint {}: `{}` is {:?} {:?}, the model needs F32 {:?}",
                    path.display(),
                    t.name(),
                    v.dtype(),
                    v.shape(),
                    t.shape()
                )));
            }
            let data: Vec<f32> = v
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            t.overwrite(&data)?;
        }
        Ok(())
    }
}
