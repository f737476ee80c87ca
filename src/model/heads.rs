//! Reward and continue heads (spec emerald.md §7.1 wiring): latent projection of z, concat h,
//! an MLP of `head_layers` × [Linear(no bias) → LN(1e-3) → SiLU], then the output layer —
//! zero-init for the 255-bin reward, xavier for the continue logit.

use super::config::WmConfig;
use super::tssm::LatentProjection;
use crate::engine::ops;
use crate::engine::tensor::Tensor;
use crate::error::Result;
use crate::nn::{Init, Linear, Mlp, ParamBuilder, Params};

pub struct Head {
    proj: LatentProjection,
    mlp: Mlp,
    out: Linear,
}

impl Head {
    pub fn new(
        pb: &mut ParamBuilder,
        name: &str,
        cfg: &WmConfig,
        outputs: usize,
        zero_out: bool,
    ) -> Head {
        pb.scope(name, |pb| {
            let proj = LatentProjection::new(pb, "proj", cfg);
            let mlp = Mlp::new(
                pb,
                "mlp",
                2 * cfg.width,
                cfg.head_width,
                cfg.head_layers,
                1e-3,
            );
            let init = if zero_out {
                Init::Zeros
            } else {
                Init::XavierUniform {
                    fan_in: cfg.head_width,
                    fan_out: outputs,
                }
            };
            let out = Linear::new(pb, "out", cfg.head_width, outputs, true, init);
            Head { proj, mlp, out }
        })
    }

    /// Overwrites the output layer's bias (outputs).
    pub fn set_output_bias(&self, p: &Params, values: &[f32]) -> Result<()> {
        match self.out.bias(p)? {
            Some(b) if b.numel() == values.len() => b.overwrite(values),
            _ => Err(crate::error::Error::Shape(format!(
                "head output bias: {} values for a layer of {} outputs",
                values.len(),
                self.out.out
            ))),
        }
    }

    /// z (N, grid², G, K), h (N, W) → (N, outputs).
    pub fn forward(&self, p: &Params, z: &Tensor, h: &Tensor) -> Result<Tensor> {
        let e = self.proj.forward(p, z)?;
        let x = ops::concat(&[&e, h], 1)?;
        self.out.forward(p, &self.mlp.forward(p, &x)?)
    }
}
