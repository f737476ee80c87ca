//! The transformer state-space model of spec emerald.md §1 and §4: latent projection, action
//! mixer and the temporal transformer with relative positions over a KV memory (TBTT).

use super::config::WmConfig;
use crate::engine::ops::{self, ConvSpec};
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};
use crate::nn::{
    BlockKv, Conv2d, Dropout, Init, LayerNorm, Linear, ParamBuilder, Params, RelTransformerBlock,
};

/// z (N, grid², groups, classes) → (N, width): Conv1×1 → proj → LN → SiLU → flatten → Linear.
pub struct LatentProjection {
    conv: Conv2d,
    norm: LayerNorm,
    lin: Linear,
    grid: usize,
    proj: usize,
}

impl LatentProjection {
    pub fn new(pb: &mut ParamBuilder, name: &str, cfg: &WmConfig) -> LatentProjection {
        let zc = cfg.latent_channels();
        let flat = cfg.grid * cfg.grid * cfg.proj_channels;
        pb.scope(name, |pb| LatentProjection {
            conv: Conv2d::new(
                pb,
                "conv",
                zc,
                cfg.proj_channels,
                ConvSpec::new(1, 1, 0),
                true,
                Init::DreamerNormal {
                    fan_in: zc,
                    fan_out: cfg.proj_channels,
                },
            ),
            norm: LayerNorm::new(pb, "norm", cfg.proj_channels, 1e-3),
            lin: Linear::new(
                pb,
                "linear",
                flat,
                cfg.width,
                true,
                Init::DreamerNormal {
                    fan_in: flat,
                    fan_out: cfg.width,
                },
            ),
            grid: cfg.grid,
            proj: cfg.proj_channels,
        })
    }

    pub fn forward(&self, p: &Params, z: &Tensor) -> Result<Tensor> {
        let n = z.shape()[0];
        let zz = z.reshape(&[n, self.grid, self.grid, z.shape()[2] * z.shape()[3]])?;
        let h = self.norm.forward_silu(p, &self.conv.forward(p, &zz)?)?;
        self.lin
            .forward(p, &h.reshape(&[n, self.grid * self.grid * self.proj])?)
    }

    /// Its parameters as `ops::fused_mlp` takes them (`None` without its biases).
    pub fn fused<'a>(&self, p: &'a Params) -> Result<Option<ops::Projection<'a>>> {
        let (Some(conv), Some(linear)) = (self.conv.pair(p)?, self.lin.pair(p)?) else {
            return Ok(None);
        };
        Ok(Some(ops::Projection {
            conv,
            norm: self.norm.pair(p)?,
            eps: self.norm.eps(),
            linear,
        }))
    }
}

/// concat(e (N, width), a (N, actions)) → Linear(no bias) → LN → SiLU → Linear(no bias) → LN
/// (spec §4.1, the post-norm variant: LN on both layers, the activation on the first).
pub struct ActionMixer {
    l1: Linear,
    n1: LayerNorm,
    l2: Linear,
    n2: LayerNorm,
}

impl ActionMixer {
    pub fn new(pb: &mut ParamBuilder, cfg: &WmConfig) -> ActionMixer {
        let (w, a) = (cfg.width, cfg.actions);
        pb.scope("mixer", |pb| ActionMixer {
            l1: Linear::new(
                pb,
                "linear1",
                w + a,
                w,
                false,
                Init::DreamerNormal {
                    fan_in: w + a,
                    fan_out: w,
                },
            ),
            n1: LayerNorm::new(pb, "norm1", w, 1e-3),
            l2: Linear::new(
                pb,
                "linear2",
                w,
                w,
                false,
                Init::DreamerNormal {
                    fan_in: w,
                    fan_out: w,
                },
            ),
            n2: LayerNorm::new(pb, "norm2", w, 1e-3),
        })
    }

    /// e (…, width), a (…, actions) → (…, width); actions pass through a/max(|a|, 1) (a no-op
    /// for one-hot actions, so it is not applied).
    pub fn forward(&self, p: &Params, e: &Tensor, a: &Tensor) -> Result<Tensor> {
        let x = ops::concat(&[e, a], e.rank() - 1)?;
        let h = self.n1.forward_silu(p, &self.l1.forward(p, &x)?)?;
        self.n2.forward(p, &self.l2.forward(p, &h)?)
    }

    /// `forward(proj(z), a)` for one step: z (N, grid², G, K), a (N, actions) → (N, width),
    /// in one dispatch where `ops::fused_mlp` applies (off the tape, narrow models on the
    /// CPU adapters' kernels: the same values), else as the ops.
    pub fn forward_latent(
        &self,
        p: &Params,
        proj: &LatentProjection,
        z: &Tensor,
        a: &Tensor,
    ) -> Result<Tensor> {
        if let Some(pr) = proj.fused(p)? {
            let layers = [
                self.l1.fused(p, Some(&self.n1), true)?,
                self.l2.fused(p, Some(&self.n2), false)?,
            ];
            if let Some(x) = ops::fused_mlp(
                &[ops::MlpPart::Latent(z, pr), ops::MlpPart::Row(a)],
                &layers,
            )? {
                return Ok(x);
            }
        }
        self.forward(p, &proj.forward(p, z)?, a)
    }
}

/// The cached keys/values of every block and the flags of the cached positions: (B, Th, W)
/// and (B, Th), Th ≤ context, and the last posterior latent of the segment that made them
/// (B, grid², G, K): the next segment's first input (TBTT). Detached.
#[derive(Clone)]
pub struct Memory {
    pub blocks: Vec<BlockKv>,
    pub flags: Tensor,
    pub last_z: Option<Tensor>,
}

/// Imagination's attention cache as a ring of C + 1 rows: per block keys and values
/// (N, C + 1, W) and the flags (N, C + 1), logical row j (time order, oldest first) stored at
/// row (j + start) mod (C + 1). Each step writes its own keys, values and flag over the
/// free row (the oldest, which leaves the window), so no step re-concatenates the cache.
pub struct RingMemory {
    pub blocks: Vec<BlockKv>,
    pub flags: Tensor,
    pub start: usize,
    /// Each block's position projection of the sinusoid table (C + 1, W), made at the first
    /// step: it depends on the parameters alone, which a rollout does not change, so the
    /// steps after the first save a matmul per block.
    pos: Vec<Tensor>,
}

impl Memory {
    pub fn len(&self) -> usize {
        self.flags.shape()[1]
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The temporal transformer: `blocks` post-norm relative-position blocks of width `width`.
pub struct TemporalTransformer {
    blocks: Vec<RelTransformerBlock>,
    context: usize,
    width: usize,
    /// Sinusoid tables by length, uploaded once each (steps reuse the same few lengths).
    tables: std::cell::RefCell<std::collections::HashMap<usize, Tensor>>,
}

impl TemporalTransformer {
    pub fn new(pb: &mut ParamBuilder, cfg: &WmConfig) -> TemporalTransformer {
        pb.scope("transformer", |pb| TemporalTransformer {
            blocks: (0..cfg.blocks)
                .map(|i| {
                    RelTransformerBlock::new(
                        pb,
                        &format!("block{i}"),
                        cfg.width,
                        cfg.heads,
                        cfg.ffn,
                        cfg.context,
                    )
                })
                .collect(),
            context: cfg.context,
            width: cfg.width,
            tables: Default::default(),
        })
    }

    fn table(&self, gpu: &crate::engine::Gpu, s: usize) -> Result<Tensor> {
        if let Some(t) = self.tables.borrow().get(&s) {
            return Ok(t.clone());
        }
        let t = gpu.upload(
            "sinusoids",
            &[s, self.width],
            &ops::sinusoid_table(s, self.width),
        )?;
        self.tables.borrow_mut().insert(s, t.clone());
        Ok(t)
    }

    /// The ring of a memory of exactly C entries (one copy per block; its extra row is where
    /// the first step writes).
    pub fn ring_from(&self, m: &Memory) -> Result<RingMemory> {
        let (n, c) = (m.flags.shape()[0], m.len());
        if c != self.context || m.blocks.len() != self.blocks.len() {
            return Err(Error::Shape(format!(
                "ring cache: a memory of {c} entries over {} blocks, the model has context {} \
                 and {} blocks",
                m.blocks.len(),
                self.context,
                self.blocks.len()
            )));
        }
        let gpu = m.flags.gpu();
        let row = gpu.zeros(&[n, 1, self.width])?;
        let blocks = m
            .blocks
            .iter()
            .map(|b| {
                Ok(BlockKv {
                    k: ops::concat(&[&b.k.detach(), &row], 1)?,
                    v: ops::concat(&[&b.v.detach(), &row], 1)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let flags = ops::concat(&[&m.flags.detach(), &gpu.zeros(&[n, 1])?], 1)?;
        Ok(RingMemory {
            blocks,
            flags,
            start: 0,
            pos: Vec::new(),
        })
    }

    /// One step x (N, 1, W) with its flags (N, 1) over a ring cache, without gradient: the
    /// step's keys, values and flag overwrite the ring's free row, each block attends over
    /// the C + 1 rows in time order, and the ring advances by one. The same result as
    /// `forward` over the memory the ring holds, with the new memory slid to C entries.
    pub fn step_ring(
        &self,
        p: &Params,
        x: &Tensor,
        flags: &Tensor,
        ring: &mut RingMemory,
        shifted: bool,
    ) -> Result<Tensor> {
        let s = self.context + 1;
        let n = ring.flags.shape()[0];
        if x.shape() != [n, 1, self.width] || flags.shape() != [n, 1] {
            return Err(Error::Shape(format!(
                "ring step: x {:?} must be ({n}, 1, {}) with flags ({n}, 1), got flags {:?}",
                x.shape(),
                self.width,
                flags.shape()
            )));
        }
        let free = (ring.start + self.context) % s;
        if ring.pos.is_empty() {
            let table = self.table(x.gpu(), s)?;
            ring.pos = x.gpu().no_grad(|| {
                self.blocks
                    .iter()
                    .map(|blk| blk.pos_projection(p, &table))
                    .collect::<Result<Vec<_>>>()
            })?;
        }
        let mut x = x.clone();
        for (i, ((blk, kv), pos)) in self
            .blocks
            .iter()
            .zip(&ring.blocks)
            .zip(&ring.pos)
            .enumerate()
        {
            let (q, own) = blk.qkv(p, &x)?;
            // The step's keys and values over the free row, and (before the first block
            // attends) its flag: one dispatch.
            let mut writes = vec![(&kv.k, 1, free, &own.k), (&kv.v, 1, free, &own.v)];
            if i == 0 {
                writes.push((&ring.flags, 1, free, flags));
            }
            ops::write_slices(&writes)?;
            x = blk.forward_ring(p, &x, &q, kv, pos, &ring.flags, shifted, ring.start)?;
        }
        if self.blocks.is_empty() {
            ops::write_slice(&ring.flags, 1, free, flags)?;
        }
        ring.start = (ring.start + 1) % s;
        Ok(x)
    }

    /// e (B, T, W) and the flags of the segment (B, T) (1 at `is_first`) over an optional
    /// memory → (h (B, T, W), the new memory: keys/values and flags slid to the context).
    /// `shifted`: imagination's flag variant. Gradients flow through the segment only.
    pub fn forward(
        &self,
        p: &Params,
        e: &Tensor,
        flags: &Tensor,
        memory: Option<&Memory>,
        shifted: bool,
        drop: Dropout,
    ) -> Result<(Tensor, Memory)> {
        let (h, memory, _) = self.forward_full(p, e, flags, memory, shifted, drop)?;
        Ok((h, memory))
    }

    /// As `forward`, also returning every block's keys and values over memory and segment
    /// (B, Th + T, W) with the flags (B, Th + T), detached: the caches imagination starts from.
    pub fn forward_full(
        &self,
        p: &Params,
        e: &Tensor,
        flags: &Tensor,
        memory: Option<&Memory>,
        shifted: bool,
        drop: Dropout,
    ) -> Result<(Tensor, Memory, Memory)> {
        if e.rank() != 3 || e.shape()[2] != self.width || flags.shape() != &e.shape()[..2] {
            return Err(Error::Shape(format!(
                "temporal transformer: e {:?} must be (B, T, {}) with flags (B, T), got flags {:?}",
                e.shape(),
                self.width,
                flags.shape()
            )));
        }
        let (b, t) = (e.shape()[0], e.shape()[1]);
        let th = memory.map_or(0, |m| m.len());
        let s = th + t;
        let all_flags = match memory {
            Some(m) => ops::concat(&[&m.flags, flags], 1)?,
            None => flags.clone(),
        };
        let table = self.table(e.gpu(), s)?;
        let mut x = e.clone();
        let mut new_blocks = Vec::with_capacity(self.blocks.len());
        let mut full_blocks = Vec::with_capacity(self.blocks.len());
        for (i, blk) in self.blocks.iter().enumerate() {
            let own = blk.kv(p, &x)?;
            let kv = match memory {
                Some(m) => BlockKv {
                    k: ops::concat(&[&m.blocks[i].k.detach(), &own.k], 1)?,
                    v: ops::concat(&[&m.blocks[i].v.detach(), &own.v], 1)?,
                },
                None => BlockKv {
                    k: own.k.clone(),
                    v: own.v.clone(),
                },
            };
            let d = Dropout {
                stream: drop.stream.wrapping_mul(16).wrapping_add(i as u64),
                ..drop
            };
            x = blk.forward(p, &x, &kv, &table, &all_flags, shifted, d)?;
            new_blocks.push(BlockKv {
                k: ops::kv_cache_append(None, &kv.k, self.context)?,
                v: ops::kv_cache_append(None, &kv.v, self.context)?,
            });
            full_blocks.push(BlockKv {
                k: kv.k.detach(),
                v: kv.v.detach(),
            });
        }
        let full = Memory {
            blocks: full_blocks,
            flags: all_flags.detach(),
            last_z: None,
        };
        let flags = ops::kv_cache_append(None, &all_flags.reshape(&[b, s, 1])?, self.context)?;
        let keep = flags.shape()[1];
        Ok((
            x,
            Memory {
                blocks: new_blocks,
                flags: flags.reshape(&[b, keep])?,
                last_z: None,
            },
            full,
        ))
    }
}
