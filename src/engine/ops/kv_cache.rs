//! The attention cache of spec emerald.md §4.4: keys and values after their projections,
//! (B, Th, 512), stored detached, appended and slid to the last C entries. Flags travel with
//! the cache the same way.

use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// [cache, new] along the time axis (axis 1), detached, keeping the last `keep` entries.
/// cache (B, Th, W) (Th may be 0: pass `None`), new (B, T, W) → (B, min(Th + T, keep), W).
pub fn kv_cache_append(cache: Option<&Tensor>, new: &Tensor, keep: usize) -> Result<Tensor> {
    if new.rank() < 2 {
        return Err(Error::Shape(format!(
            "kv_cache_append: new entries {:?} need a time axis 1",
            new.shape()
        )));
    }
    let new = new.detach();
    let joined = match cache {
        Some(c) => super::concat(&[&c.detach(), &new], 1)?,
        None => new,
    };
    let len = joined.shape()[1];
    if len <= keep {
        return Ok(joined);
    }
    super::slice(&joined, 1, len - keep, keep)
}
