//! The MaskGIT predictor of spec emerald.md §5 and the direct dynamics head.
//!
//! latent decoder: h (N, W) → Linear(no bias) → LN → SiLU → (N, grid², proj) → per-position
//! Linear → c (N, grid², Wm). Tokens (N, grid², G) hold a class 0..K or MASK = K; one
//! embedding table (K + 1, E) maps each to E values, so a position carries G·E, concatenated
//! with c → Linear → Wm, plus a learned position embedding (zero-init) → bidirectional blocks
//! → Linear → logits (N, grid², G, K). The dynamics head maps c to logits directly (S = 0,
//! the initial state, and the prior of L_dyn/L_rep).

use super::config::WmConfig;
use crate::engine::ops;
use crate::engine::tensor::Tensor;
use crate::error::Result;
use crate::nn::{
    BiTransformerBlock, Dropout, Embedding, Init, LayerNorm, Linear, ParamBuilder, Params,
};

pub struct MaskGit {
    dec_in: Linear,
    dec_norm: LayerNorm,
    dec_pos: Linear,
    embed: Embedding,
    inp: Linear,
    pos_embed: String,
    blocks: Vec<BiTransformerBlock>,
    out: Linear,
    dynamics: Linear,
    grid2: usize,
    groups: usize,
    classes: usize,
    proj: usize,
    width: usize,
    /// The first pass's all-masked tokens by sample count: a constant, filled once instead
    /// of at every imagined step (a fill dispatch each).
    all_masked: std::cell::RefCell<std::collections::HashMap<usize, Tensor>>,
}

impl MaskGit {
    pub fn new(pb: &mut ParamBuilder, cfg: &WmConfig) -> MaskGit {
        let g2 = cfg.grid * cfg.grid;
        let (w, wm, zc) = (cfg.width, cfg.mask_width, cfg.latent_channels());
        pb.scope("maskgit", |pb| MaskGit {
            dec_in: Linear::new(
                pb,
                "latent.linear",
                w,
                g2 * cfg.proj_channels,
                false,
                Init::DreamerNormal {
                    fan_in: w,
                    fan_out: g2 * cfg.proj_channels,
                },
            ),
            dec_norm: LayerNorm::new(pb, "latent.norm", g2 * cfg.proj_channels, 1e-3),
            dec_pos: Linear::new(
                pb,
                "latent.conv",
                cfg.proj_channels,
                wm,
                true,
                Init::DreamerNormal {
                    fan_in: cfg.proj_channels,
                    fan_out: wm,
                },
            ),
            embed: Embedding::new(pb, "tokens", cfg.classes + 1, cfg.token_embed),
            inp: Linear::new(
                pb,
                "input",
                cfg.groups * cfg.token_embed + wm,
                wm,
                true,
                Init::DreamerNormal {
                    fan_in: cfg.groups * cfg.token_embed + wm,
                    fan_out: wm,
                },
            ),
            pos_embed: pb.declare("positions", &[g2, wm], Init::Zeros),
            blocks: (0..cfg.mask_blocks)
                .map(|i| {
                    BiTransformerBlock::new(
                        pb,
                        &format!("block{i}"),
                        wm,
                        cfg.mask_heads,
                        cfg.mask_ffn,
                    )
                })
                .collect(),
            out: Linear::new(
                pb,
                "output",
                wm,
                zc,
                true,
                Init::DreamerNormal {
                    fan_in: wm,
                    fan_out: zc,
                },
            ),
            dynamics: Linear::new(
                pb,
                "dynamics",
                wm,
                zc,
                true,
                Init::DreamerNormal {
                    fan_in: wm,
                    fan_out: zc,
                },
            ),
            grid2: g2,
            groups: cfg.groups,
            classes: cfg.classes,
            proj: cfg.proj_channels,
            width: wm,
            all_masked: Default::default(),
        })
    }

    /// h (N, W) → c (N, grid², Wm).
    pub fn latent(&self, p: &Params, h: &Tensor) -> Result<Tensor> {
        let n = h.shape()[0];
        // SiLU(LN(h·W + b)) in one dispatch where `ops::fused_mlp` applies (the same values).
        let layer = [self.dec_in.fused(p, Some(&self.dec_norm), true)?];
        let x = match ops::fused_mlp(&[ops::MlpPart::Row(h)], &layer)? {
            Some(x) => x,
            None => self.dec_norm.forward_silu(p, &self.dec_in.forward(p, h)?)?,
        };
        self.dec_pos
            .forward(p, &x.reshape(&[n, self.grid2, self.proj])?)
    }

    /// The direct head: c → logits (N, grid², G, K).
    pub fn dynamics(&self, p: &Params, c: &Tensor) -> Result<Tensor> {
        let n = c.shape()[0];
        self.dynamics
            .forward(p, c)?
            .reshape(&[n, self.grid2, self.groups, self.classes])
    }

    /// Index of the MASK token.
    pub fn mask_token(&self) -> usize {
        self.classes
    }

    /// tokens (N, grid², G) of class indices or MASK, c (N, grid², Wm) → logits (N, grid², G, K).
    pub fn predict(
        &self,
        p: &Params,
        tokens: &Tensor,
        c: &Tensor,
        drop: Dropout,
    ) -> Result<Tensor> {
        let n = tokens.shape()[0];
        let e = self.embed.forward(p, tokens)?; // (N, grid², G, E)
        let e = e.reshape(&[n, self.grid2, e.shape()[2] * e.shape()[3]])?;
        let x = self
            .inp
            .forward(p, &ops::concat(&[&e, c], 2)?)?
            .add(p.get(&self.pos_embed)?)?;
        self.predict_from(p, x, drop)
    }

    /// The input layer's parts that stay fixed over the passes of one decoding (no
    /// gradient): `tables` (G, K + 1, Wm), row k of table g the token embedding of class k
    /// times the layer's rows of group g; `base` (N, grid², Wm) = c's share + bias +
    /// position embedding. Then a pass's input is `embedding_sum(tables, tokens, base)`:
    /// G row loads per output instead of a (G·E + Wm)-long dot product, and no embedding or
    /// concat (the same sum, reassociated: equal to `predict`'s within f32 rounding).
    fn input_tables(&self, p: &Params, c: &Tensor) -> Result<(Tensor, Tensor)> {
        let emb = self.embed.table(p)?; // (K + 1, E)
        let e = emb.shape()[1];
        let w = self.inp.weight(p)?; // (G·E + Wm, Wm): [embeddings; c] rows
        let ge = self.groups * e;
        let we = ops::slice(w, 0, 0, ge)?.reshape(&[self.groups, e, self.width])?;
        let tables = ops::matmul(emb, &we, false, false)?;
        let wc = ops::slice(w, 0, ge, self.width)?;
        let base = ops::linear(c, &wc, self.inp.bias(p)?)?.add(p.get(&self.pos_embed)?)?;
        Ok((tables, base))
    }

    /// The blocks' and the output layer's parameters for `ops::maskgit_predict`.
    fn pass_weights<'a>(&self, p: &'a Params) -> Result<ops::PassWeights<'a>> {
        let mut blocks = Vec::with_capacity(self.blocks.len());
        let mut eps = 0.0;
        for b in &self.blocks {
            let (w, e) = b.pass_block(p)?;
            blocks.push(w);
            eps = e;
        }
        let out = match self.out.pair(p)? {
            Some(o) => o,
            None => {
                return Err(crate::error::Error::Invalid(
                    "maskgit output without a bias".into(),
                ));
            }
        };
        Ok(ops::PassWeights {
            blocks,
            out,
            heads: self.blocks.first().map_or(1, |b| b.heads()),
            eps,
        })
    }

    /// `predict` from the input layer's output x (N, grid², Wm): the blocks and the output
    /// layer.
    fn predict_from(&self, p: &Params, mut x: Tensor, drop: Dropout) -> Result<Tensor> {
        let n = x.shape()[0];
        for (i, b) in self.blocks.iter().enumerate() {
            x = b.forward(
                p,
                &x,
                Dropout {
                    stream: drop.stream.wrapping_mul(8).wrapping_add(i as u64),
                    ..drop
                },
            )?;
        }
        self.out
            .forward(p, &x)?
            .reshape(&[n, self.grid2, self.groups, self.classes])
    }

    /// Imagination's decoding of spec §5 from c (N, grid², Wm), no dropout: `steps` = S
    /// MaskGIT passes over the schedule n_s (all tokens at s = 0, then the n_s
    /// lowest-confidence tokens among those sampled in the previous pass, re-predicted and
    /// re-sampled), or S = 0: one sample of the dynamics head. Samples are unimixed by `mix`;
    /// `stream(s, purpose)` names the random stream of pass s (0: sample, 1: confidence).
    /// → (logits, one-hot stoch), each (N, grid², G, K).
    pub fn decode(
        &self,
        p: &Params,
        c: &Tensor,
        steps: usize,
        mix: f32,
        seed: u64,
        stream: impl Fn(usize, u32) -> u64,
    ) -> Result<(Tensor, Tensor)> {
        let n = c.shape()[0];
        let (l, k) = (self.grid2 * self.groups, self.classes);
        let full = [n, self.grid2, self.groups, self.classes];
        if steps == 0 {
            let logits = self.dynamics(p, c)?;
            let stoch = ops::categorical_sample(&logits, mix, seed, stream(0, 0))?;
            return Ok((logits, stoch));
        }
        let off = Dropout {
            p: 0.0,
            seed,
            stream: 0,
        };
        let gpu = c.gpu();
        // Off the tape (imagination, acting), each pass's input layer is a sum of table rows.
        let tables = if gpu.wants_grad(&[c, self.inp.weight(p)?]) {
            None
        } else {
            Some(self.input_tables(p, c)?)
        };
        // Off the tape with narrow blocks, a whole pass after the tables is one dispatch.
        let pass = match &tables {
            Some(_) => Some(self.pass_weights(p)?),
            None => None,
        };
        let predict = |tokens: &Tensor| -> Result<Tensor> {
            match (&tables, &pass) {
                (Some((t, base)), Some(w)) => {
                    if let Some(l) = ops::maskgit_predict(t, tokens, base, w)? {
                        return l.reshape(&[n, self.grid2, self.groups, self.classes]);
                    }
                    self.predict_from(p, ops::embedding_sum(t, tokens, base)?, off)
                }
                _ => self.predict(p, tokens, c, off),
            }
        };
        let cached = self.all_masked.borrow().get(&n).cloned();
        let all_masked = match cached {
            Some(t) => t,
            None => {
                let t = gpu.full(&[n, self.grid2, self.groups], self.mask_token() as f32)?;
                self.all_masked.borrow_mut().insert(n, t.clone());
                t
            }
        };
        // Off the tape a pass's small steps are fused: between two passes, the merge of the
        // last prediction, the next confidences, selection and tokens are one dispatch
        // (`maskgit_step`; else its tokens in one (argmax + where) and its merge in another
        // (sample + two wheres)); the same values. On the tape (the weight is a parameter:
        // recording) the ops, with their gradients.
        let mask_tok = if gpu.wants_grad(&[self.inp.weight(p)?]) {
            Some(gpu.full(&[1, 1], self.mask_token() as f32)?)
        } else {
            None
        };
        // `pred`: the latest pass's logits (N, L, K); `mask`: that pass's mask (none for the
        // first, which predicts every token); `done`: the (logits, stoch) merged so far.
        let mut pred = predict(&all_masked)?.reshape(&[n, l, k])?;
        let mut mask: Option<Tensor> = None;
        let mut done: Option<(Tensor, Tensor)> = None;
        for (s, &count) in ops::maskgit_schedule(steps, l).iter().enumerate().skip(1) {
            // After the first pass nothing is merged yet: `pred` stands in for the kept rows.
            let step = match &mask_tok {
                None => {
                    let (lg, st) = done.as_ref().map_or((&pred, &pred), |(a, b)| (a, b));
                    ops::maskgit_step(
                        &pred,
                        mask.as_ref(),
                        lg,
                        st,
                        mix,
                        seed,
                        (stream(s - 1, 0), stream(s, 1)),
                        count,
                        self.mask_token(),
                    )?
                }
                Some(_) => None,
            };
            let tokens = match step {
                Some(st) => {
                    done = Some((st.logits, st.stoch));
                    mask = Some(st.mask);
                    st.tokens
                }
                None => {
                    let (lg, st) = self.merge(
                        &pred,
                        mask.as_ref(),
                        done.take(),
                        mix,
                        seed,
                        stream(s - 1, 0),
                        &mask_tok,
                    )?;
                    let conf =
                        ops::maskgit_confidence(&lg, &st, mask.as_ref(), seed, stream(s, 1))?;
                    let m = ops::maskgit_select(&conf, ops::Count::Fixed(count))?; // (N, L)
                    let tokens = match &mask_tok {
                        None => ops::maskgit_tokens(&m, &st, self.mask_token())?,
                        Some(t) => ops::where_select(&m, t, &ops::argmax(&st)?)?,
                    };
                    done = Some((lg, st));
                    mask = Some(m);
                    tokens
                }
            };
            pred = predict(&tokens.reshape(&[n, self.grid2, self.groups])?)?.reshape(&[n, l, k])?;
        }
        let (logits, stoch) = self.merge(
            &pred,
            mask.as_ref(),
            done,
            mix,
            seed,
            stream(steps - 1, 0),
            &mask_tok,
        )?;
        Ok((logits.reshape(&full)?, stoch.reshape(&full)?))
    }

    /// A pass's prediction `pred` (N, L, K) merged into the decoding so far: every token
    /// sampled after the first pass (no `mask`, nothing `done`), else the masked tokens
    /// re-sampled and the rest kept — fused off the tape (`mask_tok` none), the sample and
    /// two wheres on it. → (logits, stoch).
    #[allow(clippy::too_many_arguments)]
    fn merge(
        &self,
        pred: &Tensor,
        mask: Option<&Tensor>,
        done: Option<(Tensor, Tensor)>,
        mix: f32,
        seed: u64,
        stream: u64,
        mask_tok: &Option<Tensor>,
    ) -> Result<(Tensor, Tensor)> {
        let (Some(m), Some((logits, stoch))) = (mask, done) else {
            return Ok((
                pred.clone(),
                ops::categorical_sample(pred, mix, seed, stream)?,
            ));
        };
        if mask_tok.is_none() {
            return ops::maskgit_merge(m, pred, &logits, &stoch, mix, seed, stream);
        }
        let fresh = ops::categorical_sample(pred, mix, seed, stream)?;
        let s = pred.shape();
        let m3 = m.reshape(&[s[0], s[1], 1])?;
        Ok((
            ops::where_select(&m3, pred, &logits)?,
            ops::where_select(&m3, &fresh, &stoch)?,
        ))
    }

    pub fn width(&self) -> usize {
        self.width
    }
}
