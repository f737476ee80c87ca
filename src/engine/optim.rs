//! Parameter groups and Adam with global-norm clipping (`shaders/adam.wgsl`).
//!
//! A group packs its parameters into one flat buffer (more only when one would exceed a
//! binding), with gradients, first and second moments in buffers of the same layout. The
//! parameters the model sees are views into it, and their gradients are views into the flat
//! gradient buffer, so one Adam step of a group is `2·chunks + 1` dispatches whatever the
//! number of parameter tensors, and nothing is read back.

use super::gpu::{Gpu, groups_1d};
use super::params::Params;
use super::tensor::Tensor;
use crate::error::{Error, Result};

/// Workgroups of the first norm pass per chunk.
const NORM_GROUPS: usize = 64;

/// Adam hyper-parameters (torch's defaults for β and eps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// Clip the group's gradient to this global L2 norm; `None` (or ≤ 0): no clipping.
    pub clip: Option<f32>,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            clip: None,
        }
    }
}

struct Chunk {
    len: usize,
    value: Tensor,
    grad: Tensor,
    m: Tensor,
    v: Tensor,
}

/// The parameters one optimizer updates.
pub struct ParamGroup {
    name: String,
    gpu: Gpu,
    chunks: Vec<Chunk>,
    params: Vec<Tensor>,
    partials: Tensor,
    norm: Tensor,
    step: u64,
}

/// One parameter's name, shape and initial values.
#[derive(Clone)]
pub struct ParamInit<'a> {
    pub name: &'a str,
    pub shape: &'a [usize],
    pub values: Vec<f32>,
}

impl ParamGroup {
    pub fn new(gpu: &Gpu, name: &str, inits: Vec<ParamInit<'_>>) -> Result<ParamGroup> {
        let (limit, _) = gpu.max_tensor_bytes();
        let cap = (limit / 4) as usize;
        // Greedy packing; offsets rounded up to 4 elements so every parameter can be read
        // as vec4 by the fast matmul.
        let mut layout: Vec<(usize, usize)> = Vec::new(); // (chunk, offset)
        let mut sizes: Vec<usize> = vec![0];
        for init in &inits {
            let n: usize = init.shape.iter().product();
            if n != init.values.len() {
                return Err(Error::Shape(format!(
                    "parameter `{}` of group `{name}`: shape {:?} holds {} values, {} given",
                    init.name,
                    init.shape,
                    n,
                    init.values.len()
                )));
            }
            if n > cap {
                return Err(Error::TooLarge {
                    tensor: init.name.to_string(),
                    bytes: n as u64 * 4,
                    limit_name: gpu.max_tensor_bytes().1,
                    limit,
                    adapter: gpu.adapter_info().name.clone(),
                });
            }
            let mut c = sizes.len() - 1;
            if sizes[c] + n > cap {
                sizes.push(0);
                c += 1;
            }
            layout.push((c, sizes[c]));
            sizes[c] = (sizes[c] + n).div_ceil(4) * 4;
        }
        let mut chunks = Vec::with_capacity(sizes.len());
        for (ci, &len) in sizes.iter().enumerate() {
            let len = len.max(4).min(cap);
            let mut host = vec![0.0f32; len];
            for (init, &(c, off)) in inits.iter().zip(&layout) {
                if c == ci {
                    host[off..off + init.values.len()].copy_from_slice(&init.values);
                }
            }
            let label = format!("{name} parameters");
            chunks.push(Chunk {
                len,
                value: gpu.upload(&label, &[len], &host)?,
                grad: gpu.zeros(&[len])?,
                m: gpu.zeros(&[len])?,
                v: gpu.zeros(&[len])?,
            });
        }
        let mut params = Vec::with_capacity(inits.len());
        for (init, &(c, off)) in inits.iter().zip(&layout) {
            let ch = &chunks[c];
            let p = ch.value.view(init.name, off, init.shape).into_leaf();
            p.set_grad(Some(ch.grad.view(init.name, off, init.shape)));
            params.push(p);
        }
        Ok(ParamGroup {
            name: name.to_string(),
            gpu: gpu.clone(),
            partials: gpu.zeros(&[NORM_GROUPS * chunks.len()])?,
            norm: gpu.zeros(&[1])?,
            chunks,
            params,
            step: 0,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    /// The parameter leaves, in the order given to `new`.
    pub fn params(&self) -> &[Tensor] {
        &self.params
    }
    pub fn param(&self, name: &str) -> Option<&Tensor> {
        self.params.iter().find(|p| p.name() == name)
    }
    /// Number of scalar parameters (without padding).
    pub fn numel(&self) -> usize {
        self.params.iter().map(|p| p.numel()).sum()
    }
    /// Adam steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }
    /// Flat buffers the group lives in (1 unless it exceeds one binding).
    pub fn chunks(&self) -> usize {
        self.chunks.len()
    }

    pub fn zero_grad(&self) -> Result<()> {
        for c in &self.chunks {
            super::ops::fill_into(&c.grad, 0.0)?;
        }
        Ok(())
    }

    /// Records the global gradient norm into `self.norm` (2 passes, no readback).
    fn record_norm(&self) -> Result<()> {
        for (ci, c) in self.chunks.iter().enumerate() {
            let p = Params::new()
                .u(c.len)
                .u(c.grad.off())
                .u(self.partials.off() + ci * NORM_GROUPS)
                .u(0)
                .u(NORM_GROUPS);
            self.gpu.dispatch(
                "adam",
                "sumsq_partial",
                &[],
                &[c.grad.buf(), self.partials.buf()],
                &p,
                [NORM_GROUPS as u32, 1, 1],
            )?;
        }
        let p = Params::new()
            .u(NORM_GROUPS * self.chunks.len())
            .u(0)
            .u(self.partials.off())
            .u(self.norm.off())
            .u(1);
        self.gpu.dispatch(
            "adam",
            "sumsq_final",
            &[],
            &[self.partials.buf(), self.norm.buf()],
            &p,
            [1, 1, 1],
        )
    }

    /// One Adam step from the accumulated gradients, which it then clears.
    pub fn adam_step(&mut self, cfg: &AdamConfig) -> Result<()> {
        if !(cfg.lr >= 0.0
            && (0.0..1.0).contains(&cfg.beta1)
            && (0.0..1.0).contains(&cfg.beta2)
            && cfg.eps > 0.0)
        {
            return Err(Error::Invalid(format!(
                "Adam for group `{}`: need lr ≥ 0, 0 ≤ β1, β2 < 1 and eps > 0, got {cfg:?}",
                self.name
            )));
        }
        self.record_norm()?;
        self.step += 1;
        let t = self.step as i32;
        let bc1 = 1.0 - (cfg.beta1 as f64).powi(t);
        let bc2 = 1.0 - (cfg.beta2 as f64).powi(t);
        for c in &self.chunks {
            // Chunks are whole pooled buffers at offset 0 (created by upload/zeros).
            debug_assert!(c.value.off() == 0 && c.grad.off() == 0 && c.m.off() == 0);
            let p = Params::new()
                .u(c.len)
                .u(self.norm.off())
                .f(cfg.lr)
                .f(cfg.beta1)
                .f(cfg.beta2)
                .f(cfg.eps)
                .f(bc1 as f32)
                .f(bc2 as f32)
                .f(cfg.clip.unwrap_or(0.0));
            self.gpu.dispatch(
                "adam",
                "adam_step",
                &[],
                &[
                    c.value.buf(),
                    c.grad.buf(),
                    c.m.buf(),
                    c.v.buf(),
                    self.norm.buf(),
                ],
                &p,
                groups_1d(c.len),
            )?;
        }
        Ok(())
    }

    /// Moves every parameter toward `src`'s: p ← p + rate·(p_src − p) (an EMA target network,
    /// the slow critic). `src` must have the same layout: the same names and shapes in order.
    pub fn ema_from(&self, src: &ParamGroup, rate: f32) -> Result<()> {
        let same = self.chunks.len() == src.chunks.len()
            && self
                .chunks
                .iter()
                .zip(&src.chunks)
                .all(|(a, b)| a.len == b.len)
            && self.params.len() == src.params.len()
            && self
                .params
                .iter()
                .zip(&src.params)
                .all(|(a, b)| a.name() == b.name() && a.shape() == b.shape());
        if !same {
            return Err(Error::Invalid(format!(
                "EMA of group `{}` from `{}`: the groups' parameter layouts differ",
                self.name, src.name
            )));
        }
        for (d, s) in self.chunks.iter().zip(&src.chunks) {
            let p = Params::new().u(d.len).f(rate);
            self.gpu.dispatch(
                "adam",
                "ema_update",
                &[],
                &[s.value.buf(), d.value.buf()],
                &p,
                groups_1d(d.len),
            )?;
        }
        Ok(())
    }

    /// The gradient norm the last `adam_step` saw, before clipping (a readback).
    pub fn last_grad_norm(&self) -> Result<f32> {
        self.norm.item()
    }

    /// That norm as a (1,) tensor on the GPU, to read back together with other values.
    pub fn grad_norm(&self) -> &Tensor {
        &self.norm
    }

    /// Adam's first and second moments, one pair per chunk (for checkpoints).
    pub fn moments(&self) -> Vec<(&Tensor, &Tensor)> {
        self.chunks.iter().map(|c| (&c.m, &c.v)).collect()
    }

    /// Sets the step count (bias correction) when a checkpoint is restored.
    pub fn set_steps(&mut self, steps: u64) {
        self.step = steps;
    }

    /// The flat gradient of chunk `i` (tests and diagnostics).
    pub fn flat_grad(&self, i: usize) -> Option<&Tensor> {
        self.chunks.get(i).map(|c| &c.grad)
    }
}
