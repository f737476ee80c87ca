//! A narrow MLP over concatenated inputs in one dispatch (`shaders/fused_mlp.wgsl`): off the
//! tape, for the CPU presets' heads and the world model's step input, the latent
//! projections, the concat and the Linear → LayerNorm → SiLU layers that run as 3 dispatches
//! per projection, one for the concat and one or two per layer — with the same f32 values
//! where every product of the chain runs on the `shuffle` matmul (the CPU adapters' rule).

use super::maskgit_predict::Pair;
use super::matmul::shape_class;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// A latent projection's parameters (`model::tssm::LatentProjection`): the 1×1 convolution
/// C → Q (weight (1, 1, C, Q) or (C, Q), bias (Q)), its layer norm (γ, β over Q, followed by
/// SiLU, with its epsilon) and the linear layer (P·Q, E) with its bias.
pub struct Projection<'a> {
    pub conv: Pair<'a>,
    pub norm: Pair<'a>,
    pub eps: f32,
    pub linear: Pair<'a>,
}

/// One part of the MLP's input, concatenated in order along the last axis.
pub enum MlpPart<'a> {
    /// z (N, …, C) one-hot latents (P·C values a row), projected to E.
    Latent(&'a Tensor, Projection<'a>),
    /// A row (N, E) as it is.
    Row(&'a Tensor),
}

/// y = act(LN(x·W (+ b))): the layer norm (γ, β, epsilon) optional, SiLU only after one.
pub struct MlpLayer<'a> {
    pub weight: &'a Tensor,
    pub bias: Option<&'a Tensor>,
    pub norm: Option<(Pair<'a>, f32)>,
    pub silu: bool,
}

/// Widest row the kernel holds per lane (input, hidden, output, P·Q), and its program.
const MAX_WIDTH: usize = 256;
const MAX_PARTS: usize = 4;
const PROGRAM_ENTRIES: usize = 14;
/// llvmpipe stops an invocation's loops after 65535 iterations in all; the estimate below
/// counts the kernel's loops, with room to spare.
const MAX_ITERATIONS: usize = 60_000;

/// The chain's output (N, O) (O: the last layer's width), or `None` where the fused kernel
/// does not apply — a tape that wants gradients, a product of the chain not on the `shuffle`
/// matmul (the kernel needs its 8-lane subgroups and repeats its arithmetic), widths past
/// the kernel's registers, parameters in more than one buffer, layer norms with different
/// epsilons — and the caller runs the ops. Shapes that do not chain are an error.
pub fn fused_mlp(parts: &[MlpPart<'_>], layers: &[MlpLayer<'_>]) -> Result<Option<Tensor>> {
    let first = match parts.first() {
        Some(MlpPart::Latent(z, _)) | Some(MlpPart::Row(z)) => *z,
        None => return Err(Error::Shape("fused_mlp: no input parts".into())),
    };
    let Some(last) = layers.last() else {
        return Err(Error::Shape("fused_mlp: no layers".into()));
    };
    let gpu = first.gpu();
    let n = first.shape().first().copied().unwrap_or(0);
    let width_of = |t: &Tensor| t.shape().last().copied().unwrap_or(0);
    let mut params: Vec<&Tensor> = Vec::new();
    let mut data: Vec<&Tensor> = Vec::new();
    // (rows, K, N) of every product the chain replaces: each must be on `shuffle`.
    let mut products: Vec<(usize, usize, usize)> = Vec::new();
    let mut program: Vec<[usize; 4]> = Vec::new();
    let mut iterations = 0usize;
    let mut input = 0usize;
    // Every layer norm's epsilon: the kernel takes one.
    let mut epsilons: Vec<f32> = Vec::new();
    let bad = |what: String| Err(Error::Shape(format!("fused_mlp: {what}")));
    for part in parts {
        match part {
            MlpPart::Row(x) => {
                let e = x.numel().checked_div(n).unwrap_or(0);
                if x.shape().first() != Some(&n) || e * n != x.numel() {
                    return bad(format!("a row part {:?} must be ({n}, E)", x.shape()));
                }
                data.push(x);
                program.push([0, x.off(), e, 0]);
                iterations += e;
                input += e;
            }
            MlpPart::Latent(z, pr) => {
                let (cw, cb) = pr.conv;
                let (c, q) = match cw.shape() {
                    [1, 1, c, q] | [c, q] => (*c, *q),
                    s => {
                        return bad(format!(
                            "a projection's convolution {s:?} must be (1, 1, C, Q)"
                        ));
                    }
                };
                let (lw, lb) = pr.linear;
                let (flat, e) = match lw.shape() {
                    [f, e] => (*f, *e),
                    s => {
                        return bad(format!(
                            "a projection's linear layer {s:?} must be (P·Q, E)"
                        ));
                    }
                };
                let pos = z.numel().checked_div(n * c).unwrap_or(0);
                if z.shape().first() != Some(&n)
                    || pos * n * c != z.numel()
                    || pos * q != flat
                    || cb.shape() != [q]
                    || pr.norm.0.shape() != [q]
                    || pr.norm.1.shape() != [q]
                    || lb.shape() != [e]
                {
                    return bad(format!(
                        "a latent part {:?} with a projection ({c} → {q}) × P then ({flat} → {e}) \
                         does not chain",
                        z.shape()
                    ));
                }
                params.extend([cw, cb, pr.norm.0, pr.norm.1, lw, lb]);
                epsilons.push(pr.eps);
                data.push(z);
                program.push([1, z.off(), pos, c]);
                program.push([q, e, cw.off(), cb.off()]);
                program.push([pr.norm.0.off(), pr.norm.1.off(), lw.off(), lb.off()]);
                products.push((n * pos, c, q));
                products.push((n, flat, e));
                iterations += pos * (c * q.div_ceil(8) + 2 * q.div_ceil(8) + 2 * q)
                    + flat * e.div_ceil(8)
                    + 2 * e.div_ceil(8);
                if c.max(q).max(flat).max(e) > MAX_WIDTH {
                    return Ok(None);
                }
                input += e;
            }
        }
    }
    let mut k = input;
    for l in layers {
        let (kw, nw) = match l.weight.shape() {
            [a, b] => (*a, *b),
            s => return bad(format!("a layer's weight {s:?} must be (K, N)")),
        };
        let norm_ok = l
            .norm
            .is_none_or(|((g, b), _)| g.shape() == [nw] && b.shape() == [nw]);
        if kw != k
            || l.bias.is_some_and(|b| b.shape() != [nw])
            || !norm_ok
            || (l.silu && l.norm.is_none())
        {
            return bad(format!(
                "a layer ({kw}, {nw}) after a width of {k} (its bias and norm {nw} wide, SiLU \
                 only after a norm)"
            ));
        }
        params.push(l.weight);
        params.extend(l.bias);
        if let Some(((g, b), e)) = l.norm {
            params.extend([g, b]);
            epsilons.push(e);
        }
        let flags = usize::from(l.bias.is_some())
            | (usize::from(l.norm.is_some()) << 1)
            | (usize::from(l.silu) << 2);
        program.push([kw, nw, l.weight.off(), l.bias.map_or(0, |b| b.off())]);
        let (go, bo) = l.norm.map_or((0, 0), |((g, b), _)| (g.off(), b.off()));
        program.push([go, bo, flags, 0]);
        products.push((n, kw, nw));
        iterations += kw * nw.div_ceil(8) + 3 * nw.div_ceil(8) + 2 * nw;
        k = nw;
    }
    let outs = width_of(last.weight);
    let one_buffer = params.iter().all(|t| t.same_buffer(params[0]));
    let eps = epsilons.first().copied().unwrap_or(0.0);
    let one_eps = epsilons.iter().all(|e| e.to_bits() == eps.to_bits());
    let fits = n > 0
        && parts.len() <= MAX_PARTS
        && program.len() <= PROGRAM_ENTRIES
        && input <= MAX_WIDTH
        && layers.iter().all(|l| width_of(l.weight) <= MAX_WIDTH)
        && iterations + outs <= MAX_ITERATIONS
        && n.div_ceil(8) <= 65535 * 65535;
    if !fits || !one_buffer || !one_eps || gpu.wants_grad(&data) || gpu.wants_grad(&params) {
        return Ok(None);
    }
    for &(m, kk, nn) in &products {
        if gpu.variant("matmul", shape_class(1, m, kk, nn))? != "shuffle" {
            return Ok(None);
        }
    }
    let out = gpu.empty("fused mlp", &[n, outs], false)?;
    let mut p = Params::new()
        .u(n)
        .u(parts.len())
        .u(layers.len())
        .u(out.off())
        .f(eps)
        .u(0)
        .u(0)
        .u(0);
    for e in &program {
        for &x in e {
            p = p.u(x);
        }
    }
    // Unused data bindings take the first part's buffer.
    let mut bufs = vec![params[0].buf()];
    bufs.extend((0..MAX_PARTS).map(|i| data.get(i).unwrap_or(&data[0]).buf()));
    bufs.push(out.buf());
    let groups = n.div_ceil(8);
    gpu.dispatch(
        "fused_mlp",
        "fused_mlp",
        &[],
        &bufs,
        &p,
        [groups.min(65535) as u32, groups.div_ceil(65535) as u32, 1],
    )?;
    Ok(Some(out))
}
