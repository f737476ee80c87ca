//! Embedding gather, one-hot and argmax (`shaders/index.wgsl`). Index tensors are f32
//! holding exact integers; an out-of-range index gives NaN (embedding) or a zero row (one-hot).

use super::{LOOP_CHUNK, output, same_gpu};
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// base (…, D) + Σ_g tables[g, idx[…, g], :] with tables (G, V, D) and idx (…, G) → (…, D):
/// G embedding lookups summed (an out-of-range index gives NaN). No gradient: imagination's
/// MaskGIT input layer (`MaskGit::decode`), where the tables are the token embeddings times
/// the layer's weight; refused on the tape.
pub fn embedding_sum(tables: &Tensor, idx: &Tensor, base: &Tensor) -> Result<Tensor> {
    same_gpu("embedding_sum", tables, idx)?;
    same_gpu("embedding_sum", tables, base)?;
    let bad = || {
        Error::Shape(format!(
            "embedding_sum: tables {:?} must be (G, V, D), idx (…, G) and base (…, D) over the \
             same leading shape; got idx {:?}, base {:?}",
            tables.shape(),
            idx.shape(),
            base.shape()
        ))
    };
    if tables.rank() != 3 || idx.rank() < 1 || base.rank() != idx.rank() {
        return Err(bad());
    }
    let (g, v, d) = (tables.shape()[0], tables.shape()[1], tables.shape()[2]);
    let lead = &idx.shape()[..idx.rank() - 1];
    if idx.shape()[idx.rank() - 1] != g
        || &base.shape()[..base.rank() - 1] != lead
        || base.shape()[base.rank() - 1] != d
    {
        return Err(bad());
    }
    let gpu = tables.gpu();
    if gpu.wants_grad(&[tables, idx, base]) {
        return Err(Error::Invalid(
            "embedding_sum has no backward: record it under no_grad (imagination), or use \
             embedding + matmul on the tape"
                .into(),
        ));
    }
    let r: usize = lead.iter().product();
    let y = gpu.empty("embedding_sum", base.shape(), false)?;
    let p = Params::new()
        .u(r)
        .u(d)
        .u(v)
        .u(tables.off())
        .u(idx.off())
        .u(base.off())
        .u(y.off());
    // Four outputs per invocation where the rows are whole vec4s.
    let quads = [d, tables.off(), base.off(), y.off()]
        .iter()
        .all(|x| x % 4 == 0);
    let (entry, per) = if quads {
        ("embedding_sum4", 4)
    } else {
        ("embedding_sum", 1)
    };
    gpu.dispatch(
        "index",
        entry,
        &[("G", g as f64)],
        &[tables.buf(), idx.buf(), base.buf(), y.buf()],
        &p,
        groups_1d(r * d / per),
    )?;
    Ok(y)
}

/// table (V, D), idx (…) → (…, D). Gradient flows to the table only.
pub fn embedding(table: &Tensor, idx: &Tensor) -> Result<Tensor> {
    same_gpu("embedding", table, idx)?;
    if table.rank() != 2 {
        return Err(Error::Shape(format!(
            "embedding: table `{}` must be (V, D), got {:?}",
            table.name(),
            table.shape()
        )));
    }
    let (v, d) = (table.shape()[0], table.shape()[1]);
    let n = idx.numel();
    let mut out = idx.shape().to_vec();
    out.push(d);
    let gpu = table.gpu();
    let y = output(gpu, "embedding", &out, &[table])?;
    let p = Params::new()
        .u(n)
        .u(d)
        .u(v)
        .u(table.off())
        .u(idx.off())
        .u(y.off())
        .u(0);
    gpu.dispatch(
        "index",
        "embedding_forward",
        &[],
        &[table.buf(), idx.buf(), y.buf()],
        &p,
        groups_1d(n * d),
    )?;
    if y.requires_grad() {
        let ids = idx.detach();
        gpu.record(
            &y,
            vec![table.clone()],
            Box::new(move |g, _| {
                let gpu = g.gpu();
                let chunks = n.div_ceil(LOOP_CHUNK).max(1);
                let parts = gpu.empty("embedding grad", &[chunks, v, d], false)?;
                let p = Params::new()
                    .u(n)
                    .u(d)
                    .u(v)
                    .u(g.off())
                    .u(ids.off())
                    .u(0)
                    .u(LOOP_CHUNK);
                gpu.dispatch(
                    "index",
                    "embedding_backward",
                    &[],
                    &[ids.buf(), g.buf(), parts.buf()],
                    &p,
                    groups_1d(chunks * v * d),
                )?;
                Ok(vec![Some(parts.sum(0, false)?)])
            }),
        );
    }
    Ok(y)
}

/// idx (…) → (…, classes); no gradient.
pub fn one_hot(idx: &Tensor, classes: usize) -> Result<Tensor> {
    if classes == 0 {
        return Err(Error::Invalid("one_hot with 0 classes".into()));
    }
    let n = idx.numel();
    let mut out = idx.shape().to_vec();
    out.push(classes);
    let gpu = idx.gpu();
    let y = gpu.empty("one_hot", &out, false)?;
    let p = Params::new()
        .u(n)
        .u(classes)
        .u(classes)
        .u(0)
        .u(idx.off())
        .u(y.off())
        .u(0);
    gpu.dispatch(
        "index",
        "one_hot",
        &[],
        &[idx.buf(), y.buf()],
        &p,
        groups_1d(n * classes),
    )?;
    Ok(y)
}

/// x (…, D) → (…): index of the first maximum along the last axis; no gradient.
pub fn argmax(x: &Tensor) -> Result<Tensor> {
    let d = match x.shape().last() {
        Some(&d) if d > 0 => d,
        _ => {
            return Err(Error::Shape(format!(
                "argmax of `{}` {:?}: needs a non-empty last axis",
                x.name(),
                x.shape()
            )));
        }
    };
    if d > super::softmax::MAX_ROW {
        return Err(Error::Shape(format!(
            "argmax of `{}` {:?}: rows of {d} are above the kernel's {}",
            x.name(),
            x.shape(),
            super::softmax::MAX_ROW
        )));
    }
    let rows = x.numel() / d;
    let out = &x.shape()[..x.rank() - 1];
    let gpu = x.gpu();
    let y = gpu.empty("argmax", out, false)?;
    let p = Params::new()
        .u(rows)
        .u(d)
        .u(0)
        .u(x.off())
        .u(0)
        .u(y.off())
        .u(0);
    gpu.dispatch(
        "index",
        "argmax",
        &[],
        &[x.buf(), y.buf()],
        &p,
        groups_1d(rows),
    )?;
    Ok(y)
}
