//! The image encoder and decoder of spec emerald.md §3.1 (NHWC).
//!
//! Encoder: per stage `Conv2d(k4 s2 p1, no bias)` then `res_blocks` pre-activation residual
//! blocks; then `Conv2d(k3 s1 p1)` to groups·classes logits per grid position.
//! Decoder: h → Linear(no bias) → LN → SiLU → (grid, grid, proj) → Conv1×1 → 32; concat with
//! z (grid, grid, groups·classes) → Conv1×1 → last stage width; then per stage (widest first)
//! residual blocks and `ConvTranspose2d(k4 s2 p1)` to the next width (3 at the end).

use super::config::WmConfig;
use crate::engine::ops::{self, ConvSpec};
use crate::engine::tensor::Tensor;
use crate::error::Result;
use crate::nn::{Conv2d, ConvTranspose2d, Init, LayerNorm, Linear, ParamBuilder, Params, ResBlock};

fn conv_init(k: usize, cin: usize, cout: usize) -> Init {
    Init::DreamerNormal {
        fan_in: k * k * cin,
        fan_out: k * k * cout,
    }
}

pub struct Encoder {
    stages: Vec<(Conv2d, Vec<ResBlock>)>,
    head: Conv2d,
    grid: usize,
    groups: usize,
    classes: usize,
}

impl Encoder {
    pub fn new(pb: &mut ParamBuilder, cfg: &WmConfig) -> Encoder {
        pb.scope("encoder", |pb| {
            let mut cin = 3;
            let mut stages = Vec::new();
            for (i, &d) in cfg.channels.iter().enumerate() {
                let conv = Conv2d::new(
                    pb,
                    &format!("stage{i}.conv"),
                    cin,
                    d,
                    ConvSpec::new(4, 2, 1),
                    false,
                    conv_init(4, cin, d),
                );
                let res = (0..cfg.res_blocks)
                    .map(|r| ResBlock::new(pb, &format!("stage{i}.res{r}"), d))
                    .collect();
                stages.push((conv, res));
                cin = d;
            }
            let out = cfg.latent_channels();
            let head = Conv2d::new(
                pb,
                "logits",
                cin,
                out,
                ConvSpec::new(3, 1, 1),
                true,
                conv_init(3, cin, out),
            );
            Encoder {
                stages,
                head,
                grid: cfg.grid,
                groups: cfg.groups,
                classes: cfg.classes,
            }
        })
    }

    /// img (N, H, W, 3) in [−0.5, 0.5] → logits (N, grid², groups, classes).
    pub fn forward(&self, p: &Params, img: &Tensor) -> Result<Tensor> {
        let mut h = img.clone();
        for (conv, res) in &self.stages {
            h = conv.forward(p, &h)?;
            for r in res {
                h = r.forward(p, &h)?;
            }
        }
        let n = img.shape()[0];
        self.head
            .forward(p, &h)?
            .reshape(&[n, self.grid * self.grid, self.groups, self.classes])
    }
}

pub struct Decoder {
    h_in: Linear,
    h_norm: LayerNorm,
    h_conv: Conv2d,
    mix: Conv2d,
    stages: Vec<(Vec<ResBlock>, ConvTranspose2d)>,
    grid: usize,
    proj: usize,
}

impl Decoder {
    pub fn new(pb: &mut ParamBuilder, cfg: &WmConfig) -> Decoder {
        pb.scope("decoder", |pb| {
            let g2 = cfg.grid * cfg.grid;
            let flat = g2 * cfg.proj_channels;
            let h_in = Linear::new(
                pb,
                "h.linear",
                cfg.width,
                flat,
                false,
                Init::DreamerNormal {
                    fan_in: cfg.width,
                    fan_out: flat,
                },
            );
            let h_norm = LayerNorm::new(pb, "h.norm", flat, 1e-3);
            let h_conv = Conv2d::new(
                pb,
                "h.conv",
                cfg.proj_channels,
                32,
                ConvSpec::new(1, 1, 0),
                true,
                conv_init(1, cfg.proj_channels, 32),
            );
            let top = *cfg.channels.last().unwrap_or(&32);
            let zc = cfg.latent_channels() + 32;
            let mix = Conv2d::new(
                pb,
                "mix",
                zc,
                top,
                ConvSpec::new(1, 1, 0),
                true,
                conv_init(1, zc, top),
            );
            let widths: Vec<usize> = cfg.channels.iter().rev().copied().collect();
            let mut stages = Vec::new();
            for (i, &d) in widths.iter().enumerate() {
                let next = widths.get(i + 1).copied().unwrap_or(3);
                let res = (0..cfg.res_blocks)
                    .map(|r| ResBlock::new(pb, &format!("stage{i}.res{r}"), d))
                    .collect();
                let up = ConvTranspose2d::new(
                    pb,
                    &format!("stage{i}.up"),
                    d,
                    next,
                    4,
                    2,
                    1,
                    true,
                    conv_init(4, d, next),
                );
                stages.push((res, up));
            }
            Decoder {
                h_in,
                h_norm,
                h_conv,
                mix,
                stages,
                grid: cfg.grid,
                proj: cfg.proj_channels,
            }
        })
    }

    /// z (N, grid², groups, classes) one-hot, h (N, width) → mean image (N, H, W, 3).
    pub fn forward(&self, p: &Params, z: &Tensor, h: &Tensor) -> Result<Tensor> {
        let n = z.shape()[0];
        let hh = self.h_norm.forward_silu(p, &self.h_in.forward(p, h)?)?;
        let hh = hh.reshape(&[n, self.grid, self.grid, self.proj])?;
        let hh = self.h_conv.forward(p, &hh)?;
        let zc = z.shape()[2] * z.shape()[3];
        let zz = z.reshape(&[n, self.grid, self.grid, zc])?;
        let mut x = self.mix.forward(p, &ops::concat(&[&zz, &hh], 3)?)?;
        for (res, up) in &self.stages {
            for r in res {
                x = r.forward(p, &x)?;
            }
            x = up.forward(p, &x)?;
        }
        Ok(x)
    }
}
