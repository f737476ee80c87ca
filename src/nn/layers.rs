//! Layers on the tape. Each declares its parameters in a `ParamBuilder` when built and reads
//! them from the finished `Params` when run, so building (host) and running (device) are
//! apart and every parameter has one stable dotted name.

use super::init::Init;
use super::params::{ParamBuilder, Params};
use crate::engine::ops::{self, ConvSpec, MlpLayer, RelAttention};
use crate::engine::tensor::Tensor;
use crate::error::Result;

/// y = x·W (+ b), W (in, out): x (…, in) → (…, out).
pub struct Linear {
    w: String,
    b: Option<String>,
    pub out: usize,
}

impl Linear {
    pub fn new(
        pb: &mut ParamBuilder,
        name: &str,
        inp: usize,
        out: usize,
        bias: bool,
        init: Init,
    ) -> Linear {
        pb.scope(name, |pb| Linear {
            w: pb.declare("weight", &[inp, out], init),
            b: bias.then(|| pb.declare("bias", &[out], Init::Zeros)),
            out,
        })
    }
    /// With PyTorch's default init (weights and bias U(±1/√in)).
    pub fn torch(pb: &mut ParamBuilder, name: &str, inp: usize, out: usize) -> Linear {
        pb.scope(name, |pb| Linear {
            w: pb.declare("weight", &[inp, out], Init::TorchDefault { fan_in: inp }),
            b: Some(pb.declare("bias", &[out], Init::TorchDefault { fan_in: inp })),
            out,
        })
    }
    pub fn forward(&self, p: &Params, x: &Tensor) -> Result<Tensor> {
        ops::linear(x, self.weight(p)?, self.bias(p)?)
    }
    /// `relu(forward(x))`, the ReLU fused into the product's store where the bias is.
    pub fn forward_relu(&self, p: &Params, x: &Tensor) -> Result<Tensor> {
        match self.bias(p)? {
            Some(b) => ops::linear_relu(x, self.weight(p)?, b),
            None => self.forward(p, x)?.relu(),
        }
    }
    /// The weight (in, out).
    pub fn weight<'a>(&self, p: &'a Params) -> Result<&'a Tensor> {
        p.get(&self.w)
    }
    /// The bias (out), if the layer has one.
    pub fn bias<'a>(&self, p: &'a Params) -> Result<Option<&'a Tensor>> {
        self.b.as_ref().map(|b| p.get(b)).transpose()
    }
    /// (weight, bias) of a layer with a bias; `None` without one.
    pub fn pair<'a>(&self, p: &'a Params) -> Result<Option<(&'a Tensor, &'a Tensor)>> {
        match self.bias(p)? {
            Some(b) => Ok(Some((self.weight(p)?, b))),
            None => Ok(None),
        }
    }
    /// This layer, then `norm` (and SiLU after it), as a layer of `ops::fused_mlp`.
    pub fn fused<'a>(
        &self,
        p: &'a Params,
        norm: Option<&LayerNorm>,
        silu: bool,
    ) -> Result<MlpLayer<'a>> {
        Ok(MlpLayer {
            weight: self.weight(p)?,
            bias: self.bias(p)?,
            norm: match norm {
                Some(n) => Some((n.pair(p)?, n.eps())),
                None => None,
            },
            silu,
        })
    }
}

/// Affine layer norm over the last axis.
pub struct LayerNorm {
    gamma: String,
    beta: String,
    eps: f32,
}

impl LayerNorm {
    pub fn new(pb: &mut ParamBuilder, name: &str, dim: usize, eps: f32) -> LayerNorm {
        pb.scope(name, |pb| LayerNorm {
            gamma: pb.declare("weight", &[dim], Init::Ones),
            beta: pb.declare("bias", &[dim], Init::Zeros),
            eps,
        })
    }
    pub fn forward(&self, p: &Params, x: &Tensor) -> Result<Tensor> {
        ops::layer_norm(x, p.get(&self.gamma)?, p.get(&self.beta)?, self.eps)
    }
    /// `forward(x + r)` as one fused op (the same values): a post-norm residual.
    pub fn forward_add(&self, p: &Params, x: &Tensor, r: &Tensor) -> Result<Tensor> {
        ops::add_layer_norm(x, r, p.get(&self.gamma)?, p.get(&self.beta)?, self.eps)
    }
    /// (γ, β).
    pub fn pair<'a>(&self, p: &'a Params) -> Result<(&'a Tensor, &'a Tensor)> {
        Ok((p.get(&self.gamma)?, p.get(&self.beta)?))
    }
    pub fn eps(&self) -> f32 {
        self.eps
    }
    /// `silu(forward(x))` as one fused op (the same values).
    pub fn forward_silu(&self, p: &Params, x: &Tensor) -> Result<Tensor> {
        ops::layer_norm_silu(x, p.get(&self.gamma)?, p.get(&self.beta)?, self.eps)
    }
}

/// NHWC convolution, weights (K, K, Cin, Cout).
pub struct Conv2d {
    w: String,
    b: Option<String>,
    spec: ConvSpec,
}

impl Conv2d {
    pub fn new(
        pb: &mut ParamBuilder,
        name: &str,
        cin: usize,
        cout: usize,
        spec: ConvSpec,
        bias: bool,
        init: Init,
    ) -> Conv2d {
        pb.scope(name, |pb| Conv2d {
            w: pb.declare("weight", &[spec.k, spec.k, cin, cout], init),
            b: bias.then(|| pb.declare("bias", &[cout], Init::Zeros)),
            spec,
        })
    }
    pub fn forward(&self, p: &Params, x: &Tensor) -> Result<Tensor> {
        let b = match &self.b {
            Some(b) => Some(p.get(b)?),
            None => None,
        };
        ops::conv2d(x, p.get(&self.w)?, b, self.spec)
    }
    /// (weight, bias) of a convolution with a bias; `None` without one.
    pub fn pair<'a>(&self, p: &'a Params) -> Result<Option<(&'a Tensor, &'a Tensor)>> {
        match &self.b {
            Some(b) => Ok(Some((p.get(&self.w)?, p.get(b)?))),
            None => Ok(None),
        }
    }
}

/// NHWC transposed convolution (k, stride, symmetric padding).
pub struct ConvTranspose2d {
    w: String,
    b: Option<String>,
    k: usize,
    stride: usize,
    pad: usize,
}

impl ConvTranspose2d {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        pb: &mut ParamBuilder,
        name: &str,
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pad: usize,
        bias: bool,
        init: Init,
    ) -> ConvTranspose2d {
        pb.scope(name, |pb| ConvTranspose2d {
            w: pb.declare("weight", &[k, k, cin, cout], init),
            b: bias.then(|| pb.declare("bias", &[cout], Init::Zeros)),
            k,
            stride,
            pad,
        })
    }
    pub fn forward(&self, p: &Params, x: &Tensor) -> Result<Tensor> {
        let b = match &self.b {
            Some(b) => Some(p.get(b)?),
            None => None,
        };
        ops::conv_transpose2d(x, p.get(&self.w)?, b, self.k, self.stride, self.pad)
    }
}

/// `n` × [Linear (no bias) → LayerNorm(eps) → SiLU], DreamerV3-style hidden layers.
pub struct Mlp {
    layers: Vec<(Linear, LayerNorm)>,
}

impl Mlp {
    pub fn new(
        pb: &mut ParamBuilder,
        name: &str,
        inp: usize,
        width: usize,
        n: usize,
        eps: f32,
    ) -> Mlp {
        pb.scope(name, |pb| {
            let mut layers = Vec::with_capacity(n);
            let mut d = inp;
            for i in 0..n {
                let lin = Linear::new(
                    pb,
                    &format!("{i}.linear"),
                    d,
                    width,
                    false,
                    Init::DreamerNormal {
                        fan_in: d,
                        fan_out: width,
                    },
                );
                let ln = LayerNorm::new(pb, &format!("{i}.norm"), width, eps);
                layers.push((lin, ln));
                d = width;
            }
            Mlp { layers }
        })
    }
    pub fn forward(&self, p: &Params, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (lin, ln) in &self.layers {
            h = ln.forward_silu(p, &lin.forward(p, &h)?)?;
        }
        Ok(h)
    }
    /// The layers as `ops::fused_mlp` takes them.
    pub fn fused<'a>(&self, p: &'a Params) -> Result<Vec<MlpLayer<'a>>> {
        self.layers
            .iter()
            .map(|(lin, ln)| lin.fused(p, Some(ln), true))
            .collect()
    }
}

/// Pre-activation residual block (spec §3.1): y = x + Conv3×3(SiLU(LN(Conv3×3(SiLU(LN(x)))))),
/// LN over channels with eps 1e-3, convolutions without bias.
pub struct ResBlock {
    n1: LayerNorm,
    c1: Conv2d,
    n2: LayerNorm,
    c2: Conv2d,
}

impl ResBlock {
    pub fn new(pb: &mut ParamBuilder, name: &str, c: usize) -> ResBlock {
        let init = Init::DreamerNormal {
            fan_in: 9 * c,
            fan_out: 9 * c,
        };
        pb.scope(name, |pb| ResBlock {
            n1: LayerNorm::new(pb, "norm1", c, 1e-3),
            c1: Conv2d::new(pb, "conv1", c, c, ConvSpec::new(3, 1, 1), false, init),
            n2: LayerNorm::new(pb, "norm2", c, 1e-3),
            c2: Conv2d::new(pb, "conv2", c, c, ConvSpec::new(3, 1, 1), false, init),
        })
    }
    pub fn forward(&self, p: &Params, x: &Tensor) -> Result<Tensor> {
        let h = self.c1.forward(p, &self.n1.forward_silu(p, x)?)?;
        let h = self.c2.forward(p, &self.n2.forward_silu(p, &h)?)?;
        x.add(&h)
    }
}

/// Dropout settings of one forward pass (probability 0 when acting or imagining).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dropout {
    pub p: f32,
    pub seed: u64,
    pub stream: u64,
}

impl Dropout {
    pub const OFF: Dropout = Dropout {
        p: 0.0,
        seed: 0,
        stream: 0,
    };
    fn apply(&self, x: &Tensor, tag: u64) -> Result<Tensor> {
        if self.p <= 0.0 {
            return Ok(x.clone());
        }
        ops::dropout(
            x,
            self.p,
            self.seed,
            self.stream.wrapping_mul(64).wrapping_add(tag),
        )
    }
}

/// Post-norm transformer block of spec §4.1 with relative-position attention:
/// x ← LN(x + Drop(MHSA(x))), x ← LN(x + Drop(W2·ReLU(W1·x))), LN eps 1e-6, PyTorch-default
/// Linear inits, zero-init biases u and v, a learned projection of the sinusoid table.
pub struct RelTransformerBlock {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    pos: Linear,
    u: String,
    vb: String,
    n1: LayerNorm,
    ff1: Linear,
    ff2: Linear,
    n2: LayerNorm,
    pub heads: usize,
    pub context: usize,
}

/// Keys and values of one block for the attention: the cached memory (detached) and the
/// segment's own, (B, S, W).
#[derive(Clone)]
pub struct BlockKv {
    pub k: Tensor,
    pub v: Tensor,
}

impl RelTransformerBlock {
    pub fn new(
        pb: &mut ParamBuilder,
        name: &str,
        width: usize,
        heads: usize,
        ffn: usize,
        context: usize,
    ) -> RelTransformerBlock {
        pb.scope(name, |pb| RelTransformerBlock {
            q: Linear::torch(pb, "attn.query", width, width),
            k: Linear::torch(pb, "attn.key", width, width),
            v: Linear::torch(pb, "attn.value", width, width),
            o: Linear::torch(pb, "attn.output", width, width),
            pos: Linear::torch(pb, "attn.pos", width, width),
            u: pb.declare("attn.u", &[width], Init::Zeros),
            vb: pb.declare("attn.v", &[width], Init::Zeros),
            n1: LayerNorm::new(pb, "norm1", width, 1e-6),
            ff1: Linear::torch(pb, "ffn.0", width, ffn),
            ff2: Linear::torch(pb, "ffn.1", ffn, width),
            n2: LayerNorm::new(pb, "norm2", width, 1e-6),
            heads,
            context,
        })
    }

    /// The step's query and its keys and values (B, T, W), in one product where it can:
    /// imagination's step, which appends the keys and values to its ring.
    pub fn qkv(&self, p: &Params, x: &Tensor) -> Result<(Tensor, BlockKv)> {
        let (q, k, v) = query_key_value(p, x, [&self.q, &self.k, &self.v])?;
        Ok((q, BlockKv { k, v }))
    }

    /// The segment's keys and values (B, T, W), to append to a memory.
    pub fn kv(&self, p: &Params, x: &Tensor) -> Result<BlockKv> {
        Ok(BlockKv {
            k: self.k.forward(p, x)?,
            v: self.v.forward(p, x)?,
        })
    }

    /// x (B, T, W) over keys `kv` (B, S, W) whose last T rows are this segment's (from
    /// `kv`), with the sinusoid table `table` (S, W) and key flags (B, S).
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        p: &Params,
        x: &Tensor,
        kv: &BlockKv,
        table: &Tensor,
        flags: &Tensor,
        shifted: bool,
        drop: Dropout,
    ) -> Result<Tensor> {
        let pos = self.pos.forward(p, table)?;
        self.forward_with(p, x, None, kv, &pos, flags, shifted, drop, None)
    }

    /// The position projection of a sinusoid table (S, W) → (S, W), which `forward_ring`
    /// takes made once per rollout.
    pub fn pos_projection(&self, p: &Params, table: &Tensor) -> Result<Tensor> {
        self.pos.forward(p, table)
    }

    /// `forward` over keys, values and flags kept as a ring rotated by `ring` rows (logical
    /// key j at row (j + ring) mod S; see `ops::rel_pos_attention_ring`), without gradient:
    /// imagination's cache; `q` is the step's query (`qkv`), `pos` is `pos_projection` of
    /// the table.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_ring(
        &self,
        p: &Params,
        x: &Tensor,
        q: &Tensor,
        kv: &BlockKv,
        pos: &Tensor,
        flags: &Tensor,
        shifted: bool,
        ring: usize,
    ) -> Result<Tensor> {
        self.forward_with(
            p,
            x,
            Some(q),
            kv,
            pos,
            flags,
            shifted,
            Dropout::OFF,
            Some(ring),
        )
    }

    /// The block over `pos`, the position projection of the sinusoid table (S, W), with
    /// the query `q` of x when it is made already.
    #[allow(clippy::too_many_arguments)]
    fn forward_with(
        &self,
        p: &Params,
        x: &Tensor,
        q: Option<&Tensor>,
        kv: &BlockKv,
        pos: &Tensor,
        flags: &Tensor,
        shifted: bool,
        drop: Dropout,
        ring: Option<usize>,
    ) -> Result<Tensor> {
        let q = match q {
            Some(q) => q.clone(),
            None => self.q.forward(p, x)?,
        };
        let cfg = RelAttention {
            heads: self.heads,
            context: self.context,
            shifted,
            dropout: drop.p,
            seed: drop.seed,
            stream: drop.stream.wrapping_mul(64),
        };
        let (u, vb) = (p.get(&self.u)?, p.get(&self.vb)?);
        let a = match ring {
            None => ops::rel_pos_attention(&q, &kv.k, &kv.v, pos, u, vb, flags, &cfg)?,
            Some(r) => ops::rel_pos_attention_ring(&q, &kv.k, &kv.v, pos, u, vb, flags, &cfg, r)?,
        };
        let a = drop.apply(&self.o.forward(p, &a)?, 1)?;
        let x = self.n1.forward_add(p, x, &a)?;
        let f = self.ff2.forward(p, &self.ff1.forward_relu(p, &x)?)?;
        let f = drop.apply(&f, 2)?;
        self.n2.forward_add(p, &x, &f)
    }
}

/// The query, key and value layers of x in one product where `ops::linear_stack` can (no
/// gradient, the three laid out evenly in one parameter buffer), else one each.
fn query_key_value(
    p: &Params,
    x: &Tensor,
    layers: [&Linear; 3],
) -> Result<(Tensor, Tensor, Tensor)> {
    let mut wb = Vec::with_capacity(3);
    for l in layers {
        if let Some(b) = l.bias(p)? {
            wb.push((l.weight(p)?, b));
        }
    }
    if wb.len() == 3
        && let Some(mut out) = ops::linear_stack(x, &wb)?
        && out.len() == 3
    {
        let v = out.pop();
        let k = out.pop();
        let q = out.pop();
        if let (Some(q), Some(k), Some(v)) = (q, k, v) {
            return Ok((q, k, v));
        }
    }
    Ok((
        layers[0].forward(p, x)?,
        layers[1].forward(p, x)?,
        layers[2].forward(p, x)?,
    ))
}

/// Post-norm bidirectional transformer block (the MaskGIT predictor's, spec §5):
/// x ← LN(x + Drop(MHA(x))), x ← LN(x + Drop(W2·ReLU(W1·x))), LN eps 1e-6.
pub struct BiTransformerBlock {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    n1: LayerNorm,
    ff1: Linear,
    ff2: Linear,
    n2: LayerNorm,
    heads: usize,
}

impl BiTransformerBlock {
    pub fn new(
        pb: &mut ParamBuilder,
        name: &str,
        width: usize,
        heads: usize,
        ffn: usize,
    ) -> BiTransformerBlock {
        pb.scope(name, |pb| BiTransformerBlock {
            q: Linear::torch(pb, "attn.query", width, width),
            k: Linear::torch(pb, "attn.key", width, width),
            v: Linear::torch(pb, "attn.value", width, width),
            o: Linear::torch(pb, "attn.output", width, width),
            n1: LayerNorm::new(pb, "norm1", width, 1e-6),
            ff1: Linear::torch(pb, "ffn.0", width, ffn),
            ff2: Linear::torch(pb, "ffn.1", ffn, width),
            n2: LayerNorm::new(pb, "norm2", width, 1e-6),
            heads,
        })
    }

    /// x (B, T, W) → (B, T, W).
    pub fn forward(&self, p: &Params, x: &Tensor, drop: Dropout) -> Result<Tensor> {
        let (q, k, v) = query_key_value(p, x, [&self.q, &self.k, &self.v])?;
        let a = ops::multi_head_attention(
            &q,
            &k,
            &v,
            self.heads,
            drop.p,
            drop.seed,
            drop.stream.wrapping_mul(64).wrapping_add(3),
        )?;
        let a = drop.apply(&self.o.forward(p, &a)?, 1)?;
        let x = self.n1.forward_add(p, x, &a)?;
        let f = self.ff2.forward(p, &self.ff1.forward_relu(p, &x)?)?;
        let f = drop.apply(&f, 2)?;
        self.n2.forward_add(p, &x, &f)
    }

    pub fn heads(&self) -> usize {
        self.heads
    }

    /// The block's parameters for the fused MaskGIT pass (`ops::maskgit_predict`), and its
    /// layer norms' epsilon (both norms', equal by construction).
    pub fn pass_block<'a>(&self, p: &'a Params) -> Result<(ops::PassBlock<'a>, f32)> {
        let lin = |l: &Linear| -> Result<(&'a Tensor, &'a Tensor)> {
            l.pair(p)?
                .ok_or_else(|| crate::error::Error::Invalid("a block layer without a bias".into()))
        };
        Ok((
            ops::PassBlock {
                q: lin(&self.q)?,
                k: lin(&self.k)?,
                v: lin(&self.v)?,
                o: lin(&self.o)?,
                norm1: self.n1.pair(p)?,
                ffn1: lin(&self.ff1)?,
                ffn2: lin(&self.ff2)?,
                norm2: self.n2.pair(p)?,
            },
            self.n1.eps(),
        ))
    }
}

/// A learned table (rows, dim) looked up by index.
pub struct Embedding {
    table: String,
}

impl Embedding {
    /// The table (rows, dim).
    pub fn table<'a>(&self, p: &'a Params) -> Result<&'a Tensor> {
        p.get(&self.table)
    }
    pub fn new(pb: &mut ParamBuilder, name: &str, rows: usize, dim: usize) -> Embedding {
        pb.scope(name, |pb| Embedding {
            table: pb.declare(
                "weight",
                &[rows, dim],
                Init::DreamerNormal {
                    fan_in: rows,
                    fan_out: dim,
                },
            ),
        })
    }
    /// idx (…) f32 indices → (…, dim).
    pub fn forward(&self, p: &Params, idx: &Tensor) -> Result<Tensor> {
        ops::embedding(p.get(&self.table)?, idx)
    }
}
