//! Reward and continue heads (spec emerald.md §7.1 wiring): latent projection of z, concat h,
//! an MLP of `head_layers` × [Linear(no bias) → LN(1e-3) → SiLU], then the output layer —
//! zero-init for the 255-bin reward, xavier for the continue logit.

use super::config::WmConfig;
use super::tssm::LatentProjection;
use crate::engine::ops::{self, MlpPart};
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};
use crate::nn::{Init, Linear, Mlp, ParamBuilder, Params};

pub struct Head {
    proj: LatentProjection,
    /// With `WmConfig::reward_prev` (the reward head only): z_{t−1}'s projection; the MLP
    /// then reads [proj(z_t), h_t, prev(z_{t−1}), a_{t−1}].
    prev: Option<LatentProjection>,
    mlp: Mlp,
    out: Linear,
}

/// The previous step a head reads with `WmConfig::reward_prev`: z_{t−1} (N, grid², G, K)
/// and the one-hot a_{t−1} (N, actions) that led from it to the head's state (both zero
/// where there is none: an episode's first step).
#[derive(Clone, Copy)]
pub struct Previous<'a> {
    pub z: &'a Tensor,
    pub action: &'a Tensor,
}

impl Head {
    pub fn new(
        pb: &mut ParamBuilder,
        name: &str,
        cfg: &WmConfig,
        outputs: usize,
        zero_out: bool,
        reads_prev: bool,
    ) -> Head {
        pb.scope(name, |pb| {
            let proj = LatentProjection::new(pb, "proj", cfg);
            let prev = reads_prev.then(|| LatentProjection::new(pb, "prev_proj", cfg));
            let extra = if reads_prev {
                cfg.width + cfg.actions
            } else {
                0
            };
            let mlp = Mlp::new(
                pb,
                "mlp",
                2 * cfg.width + extra,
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
            Head {
                proj,
                prev,
                mlp,
                out,
            }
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

    /// z (N, grid², G, K), h (N, W) → (N, outputs). A head that reads the previous step
    /// needs `prev`; one that does not ignores it.
    pub fn forward(
        &self,
        p: &Params,
        z: &Tensor,
        h: &Tensor,
        prev: Option<Previous<'_>>,
    ) -> Result<Tensor> {
        if let Some(y) = self.forward_fused(p, z, h, prev)? {
            return Ok(y);
        }
        let e = self.proj.forward(p, z)?;
        let x = match (&self.prev, prev) {
            (None, _) => ops::concat(&[&e, h], 1)?,
            (Some(pp), Some(pr)) => {
                let ep = pp.forward(p, pr.z)?;
                ops::concat(&[&e, h, &ep, pr.action], 1)?
            }
            (Some(_), None) => {
                return Err(Error::Invalid(
                    "this reward head reads the previous step (wm.reward_prev): pass it".into(),
                ));
            }
        };
        self.out.forward(p, &self.mlp.forward(p, &x)?)
    }

    /// `forward` in one dispatch where `ops::fused_mlp` applies (off the tape, narrow heads
    /// on the CPU adapters' kernels: the same values); `None` otherwise.
    fn forward_fused(
        &self,
        p: &Params,
        z: &Tensor,
        h: &Tensor,
        prev: Option<Previous<'_>>,
    ) -> Result<Option<Tensor>> {
        let Some(proj) = self.proj.fused(p)? else {
            return Ok(None);
        };
        let mut parts = vec![MlpPart::Latent(z, proj), MlpPart::Row(h)];
        match (&self.prev, prev) {
            (None, _) => {}
            (Some(pp), Some(pr)) => {
                let Some(prev_proj) = pp.fused(p)? else {
                    return Ok(None);
                };
                parts.extend([MlpPart::Latent(pr.z, prev_proj), MlpPart::Row(pr.action)]);
            }
            // The chain names the missing input.
            (Some(_), None) => return Ok(None),
        }
        let mut layers = self.mlp.fused(p)?;
        layers.push(self.out.fused(p, None, false)?);
        ops::fused_mlp(&parts, &layers)
    }
}
