//! Half-precision scopes: where the `tiled_f16` matmul may compute with f16 operands.
//!
//! Inside [`Gpu::half_precision`], a product that no gradient flows through (not recorded
//! on the tape) and whose `matmul` variant is `tiled_f16` rounds its operands to f16 and
//! accumulates in f32 (`shaders/matmul_f16.wgsl`). Everything else — every recorded product,
//! every backward, everything outside a scope — computes in f32, so training stays f32 and
//! only what is asked for (imagination) changes. A parameter's f16 copy is made once per
//! outermost scope and reused by every product that reads it there (a rollout reads each
//! weight H × S times); the copies are dropped when the outermost scope ends, so a weight
//! updated between scopes is never read stale.

use super::gpu::{Gpu, groups_1d};
use super::params::Params;
use super::pool::GpuBuffer;
use super::tensor::Tensor;
use crate::error::Result;
use std::collections::HashMap;
use std::rc::Rc;

/// A parameter's f16 copy: (its buffer, element offset, K, N, K stride, N stride).
type CopyKey = (usize, usize, usize, usize, usize, usize);

#[derive(Default)]
pub(crate) struct HalfState {
    depth: u32,
    copies: HashMap<CopyKey, Rc<GpuBuffer>>,
}

impl Gpu {
    /// Runs `f` with half precision allowed (see the module docs); scopes nest.
    pub fn half_precision<R>(&self, f: impl FnOnce() -> R) -> R {
        self.0.half.borrow_mut().depth += 1;
        let r = f();
        let mut st = self.0.half.borrow_mut();
        st.depth -= 1;
        if st.depth == 0 {
            st.copies.clear();
        }
        r
    }

    /// Whether a `half_precision` scope is open.
    pub fn half_active(&self) -> bool {
        self.0.half.borrow().depth > 0
    }

    /// Parameter f16 copies held by the open scope (tests).
    #[doc(hidden)]
    pub fn half_copies(&self) -> usize {
        self.0.half.borrow().copies.len()
    }
}

/// op(B) (K, N) at element offset `off` with strides (`sk`, `sn`), `batch` of them `sb`
/// apart, as a contiguous f16 (batch, K, N) buffer: a parameter's (a leaf, unbatched) copy
/// comes from the scope's cache, made on first use; anything else is converted afresh.
pub(crate) fn f16_operand(
    b: &Tensor,
    [k, n, batch]: [usize; 3],
    [off, sb, sk, sn]: [usize; 4],
) -> Result<Rc<GpuBuffer>> {
    let gpu = b.gpu();
    let key = (Rc::as_ptr(&b.0.buf) as usize, off, k, n, sk, sn);
    let cacheable = b.0.is_leaf && batch == 1;
    if cacheable && let Some(c) = gpu.0.half.borrow().copies.get(&key) {
        return Ok(c.clone());
    }
    let len = k * n * batch;
    // f16 pairs in f32-sized words.
    let buf = Rc::new(gpu.alloc("f16 copy", len.div_ceil(2), false)?);
    let p = Params::new().u(k).u(n).u(batch).u(off).u(sb).u(sk).u(sn);
    gpu.dispatch(
        "matmul_f16",
        "to_f16",
        &[],
        &[b.buf(), &buf],
        &p,
        groups_1d(len),
    )?;
    if cacheable {
        gpu.0.half.borrow_mut().copies.insert(key, buf.clone());
    }
    Ok(buf)
}
