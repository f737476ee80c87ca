//! Reward and continue heads (spec emerald.md §7.1 wiring): latent projection of z, concat h,
//! an MLP of `head_layers` × [Linear(no bias) → LN(1e-3) → SiLU], then the output layer —
//! zero-init for the 255-bin reward, xavier for the continue logit.

use super::config::WmConfig;
use super::tssm::LatentProjection;
use crate::engine::ops;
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
    /// With `WmConfig::reward_by_action` (the reward head only): the number of actions. The
    /// output layer then gives a shared set of logits and one offset per action; a_{t−1}'s
    /// offset is added (none at an episode's first step, whose a_{t−1} is zero).
    by_action: Option<usize>,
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
        by_action: bool,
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
            let by_action = by_action.then_some(cfg.actions);
            let width = outputs * (1 + by_action.unwrap_or(0));
            let init = if zero_out {
                Init::Zeros
            } else {
                Init::XavierUniform {
                    fan_in: cfg.head_width,
                    fan_out: width,
                }
            };
            let out = Linear::new(pb, "out", cfg.head_width, width, true, init);
            Head {
                proj,
                prev,
                mlp,
                out,
                by_action,
            }
        })
    }

    /// Overwrites the output layer's bias (outputs; the shared logits with
    /// `reward_by_action`, the actions' offsets zero).
    pub fn set_output_bias(&self, p: &Params, values: &[f32]) -> Result<()> {
        let mut values = values.to_vec();
        values.resize(values.len() * (1 + self.by_action.unwrap_or(0)), 0.0);
        match self.out.bias(p)? {
            Some(b) if b.numel() == values.len() => b.overwrite(&values),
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
        let y = self.out.forward(p, &self.mlp.forward(p, &x)?)?;
        match (self.by_action, prev) {
            (None, _) => Ok(y),
            // shared + (N, 1, A) · (N, A, outputs): a_{t−1}'s offset added. A reward that is a
            // product of the action and something h holds (memory's [a = cue]) is then
            // linear in h per action, so its gradient reaches h at first order (through the
            // shared logits alone it is an XOR the MLP must build first, whose first-order
            // gradient is zero by symmetry).
            (Some(a), Some(pr)) => {
                let n = y.shape()[0];
                let outputs = y.shape()[1] / (1 + a);
                let shared = ops::slice(&y, 1, 0, outputs)?;
                let offsets = ops::slice(&y, 1, outputs, a * outputs)?.reshape(&[n, a, outputs])?;
                let pick = pr.action.reshape(&[n, 1, a])?;
                shared.add(&ops::matmul(&pick, &offsets, false, false)?.reshape(&[n, outputs])?)
            }
            (Some(_), None) => Err(Error::Invalid(
                "this reward head reads a_{t−1} (wm.reward_by_action): pass the previous step"
                    .into(),
            )),
        }
    }
}
