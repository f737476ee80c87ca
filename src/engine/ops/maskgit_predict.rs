//! One MaskGIT decoding pass's prediction in one dispatch (`shaders/maskgit_predict.wgsl`):
//! off the tape, for narrow predictors (the CPU presets' width 8), the embedding sum, the
//! bidirectional blocks and the output layer that `MaskGit::predict_from` runs as 9
//! dispatches a block — with the same f32 values where the chain runs the CPU adapters'
//! kernels (`mha_fused`, the shuffle matmuls).

use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// A linear layer's weight (in, out) and bias (out), or a layer norm's γ and β.
pub type Pair<'a> = (&'a Tensor, &'a Tensor);

/// One post-norm bidirectional block's parameters (`nn::BiTransformerBlock`).
pub struct PassBlock<'a> {
    pub q: Pair<'a>,
    pub k: Pair<'a>,
    pub v: Pair<'a>,
    pub o: Pair<'a>,
    pub norm1: Pair<'a>,
    pub ffn1: Pair<'a>,
    pub ffn2: Pair<'a>,
    pub norm2: Pair<'a>,
}

/// The predictor after its input layer: blocks, then the output layer.
pub struct PassWeights<'a> {
    pub blocks: Vec<PassBlock<'a>>,
    pub out: Pair<'a>,
    pub heads: usize,
    /// The blocks' layer-norm epsilon.
    pub eps: f32,
}

/// Widest predictor (width), head width, FFN and output the kernel holds per lane.
const MAX_WIDTH: usize = 16;
const MAX_ROW: usize = 32;
/// Positions of a sample (one workgroup of ⌈P/8⌉ SIMD groups) and blocks (uniform block).
const MAX_POSITIONS: usize = 32;
const MAX_BLOCKS: usize = 2;

/// logits (N, P, O) of one pass from `tables` (G, V, W) (row t of table g: token t's
/// embedding times the input layer's rows of group g), `tokens` (N, P, G) and `base`
/// (N, P, W); `None` where the fused kernel does not apply — a tape that wants gradients,
/// the `mha` family not on `fused` (the kernel needs its 8-lane subgroups), sizes past the
/// kernel's registers, parameters in more than one buffer — and the caller runs the ops.
pub fn maskgit_predict(
    tables: &Tensor,
    tokens: &Tensor,
    base: &Tensor,
    wts: &PassWeights<'_>,
) -> Result<Option<Tensor>> {
    let (ts, ks, bs) = (tables.shape(), tokens.shape(), base.shape());
    if ts.len() != 3
        || ks.len() != 3
        || bs.len() != 3
        || ks[..2] != bs[..2]
        || ts[0] != ks[2]
        || ts[2] != bs[2]
    {
        return Err(Error::Shape(format!(
            "maskgit_predict: tables {ts:?} must be (G, V, W), tokens {ks:?} (N, P, G) and base \
             {bs:?} (N, P, W)"
        )));
    }
    let (n, positions, groups, width) = (ks[0], ks[1], ks[2], bs[2]);
    let (ow, ob) = wts.out;
    let outs = ow.shape().last().copied().unwrap_or(0);
    let ffn = wts
        .blocks
        .first()
        .map_or(0, |b| b.ffn1.0.shape().last().copied().unwrap_or(0));
    let gpu = tables.gpu();
    let mut params: Vec<&Tensor> = vec![ow, ob];
    for b in &wts.blocks {
        for (w, x) in [b.q, b.k, b.v, b.o, b.norm1, b.ffn1, b.ffn2, b.norm2] {
            params.extend([w, x]);
        }
    }
    let one_buffer = params
        .iter()
        .all(|t| std::rc::Rc::ptr_eq(&t.0.buf, &ow.0.buf));
    let fits = n > 0
        && positions > 0
        && positions <= MAX_POSITIONS
        && width <= MAX_WIDTH
        && wts.heads > 0
        && width.is_multiple_of(wts.heads)
        && (1..=MAX_ROW).contains(&ffn)
        && (1..=MAX_ROW).contains(&outs)
        && (1..=MAX_BLOCKS).contains(&wts.blocks.len())
        && n <= 65535 * 65535;
    if !fits
        || !one_buffer
        || gpu.wants_grad(&[tables, tokens, base])
        || gpu.wants_grad(&params)
        || gpu.variant("mha", "all")? != "fused"
    {
        return Ok(None);
    }
    let shape_ok = |t: &Tensor, s: &[usize]| t.shape() == s;
    let layers_ok = wts.blocks.iter().all(|b| {
        [b.q, b.k, b.v, b.o]
            .iter()
            .all(|(w, x)| shape_ok(w, &[width, width]) && shape_ok(x, &[width]))
            && [b.norm1, b.norm2]
                .iter()
                .all(|(g, x)| shape_ok(g, &[width]) && shape_ok(x, &[width]))
            && shape_ok(b.ffn1.0, &[width, ffn])
            && shape_ok(b.ffn1.1, &[ffn])
            && shape_ok(b.ffn2.0, &[ffn, width])
            && shape_ok(b.ffn2.1, &[width])
    }) && shape_ok(ow, &[width, outs])
        && shape_ok(ob, &[outs]);
    if !layers_ok {
        return Err(Error::Shape(format!(
            "maskgit_predict: every block's layers must be {width} wide (FFN {ffn}) and the \
             output layer ({width}, {outs})"
        )));
    }
    let out = gpu.empty("maskgit logits", &[n, positions, outs], false)?;
    let d = width / wts.heads;
    let mut p = Params::new()
        .u(n)
        .u(ts[1])
        .u(tables.off())
        .u(tokens.off())
        .u(base.off())
        .u(out.off())
        .u(ow.off())
        .u(ob.off())
        .f(1.0 / (d as f32).sqrt())
        .f(wts.eps)
        .u(0)
        .u(0);
    for b in &wts.blocks {
        for (w, x) in [b.q, b.k, b.v, b.o, b.norm1, b.ffn1, b.ffn2, b.norm2] {
            p = p.u(w.off()).u(x.off());
        }
    }
    let pg = positions.div_ceil(8);
    gpu.dispatch(
        "maskgit_predict",
        "maskgit_predict",
        &[
            ("P", positions as f64),
            ("PG", pg as f64),
            ("W", width as f64),
            ("H", wts.heads as f64),
            ("F", ffn as f64),
            ("G", groups as f64),
            ("O", outs as f64),
            ("NB", wts.blocks.len() as f64),
        ],
        &[ow.buf(), tables.buf(), tokens.buf(), base.buf(), out.buf()],
        &p,
        [n.min(65535) as u32, n.div_ceil(65535) as u32, 1],
    )?;
    Ok(Some(out))
}
