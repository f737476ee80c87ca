//! Actor-critic and imagination constants (spec §7; `paper()` values).

use crate::engine::optim::AdamConfig;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentConfig {
    /// Imagination horizon H (15).
    pub horizon: usize,
    /// Imagination starts: every `img_stride`-th posterior state of each sequence (spec §7.2
    /// [?]: 1 = every state of the batch, B·T = 1024 as TWISTER; EMERALD's config names 4).
    pub img_stride: usize,
    /// MaskGIT decoding passes per imagined frame S (3; 0 = the linear dynamics head).
    pub mask_steps: usize,
    pub gamma: f32,
    pub lambda: f32,
    /// Entropy bonus η (3e-4).
    pub entropy: f32,
    /// Weight of the slow-critic regulariser (1.0) and the slow critic's EMA rate (0.02).
    pub slow_reg: f32,
    pub slow_rate: f32,
    /// Return normalisation: EMA rate (0.01), quantiles (5 %, 95 %), scale floor (1).
    pub retnorm_rate: f32,
    pub retnorm_quantiles: (f32, f32),
    pub retnorm_limit: f32,
    /// Unimix of the policy and of the imagined latents (1 %).
    pub unimix: f32,
    /// Updates of the world model alone before the actor and critic start (0, the paper's:
    /// from the first). At small scale a policy trained on a model that cannot yet imagine
    /// the task collapses before the model can (issue 35).
    pub actor_wait: u64,
    pub wm_adam: AdamConfig,
    pub actor_adam: AdamConfig,
    pub critic_adam: AdamConfig,
}

impl AgentConfig {
    pub fn paper() -> AgentConfig {
        let ac = AdamConfig {
            lr: 3e-5,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
            clip: Some(100.0),
        };
        AgentConfig {
            horizon: 15,
            img_stride: 1,
            mask_steps: 3,
            gamma: 0.997,
            lambda: 0.95,
            entropy: 3e-4,
            slow_reg: 1.0,
            slow_rate: 0.02,
            retnorm_rate: 0.01,
            retnorm_quantiles: (0.05, 0.95),
            retnorm_limit: 1.0,
            unimix: 0.01,
            actor_wait: 0,
            wm_adam: AdamConfig {
                lr: 1e-4,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                clip: Some(1000.0),
            },
            actor_adam: ac,
            critic_adam: ac,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.horizon == 0 {
            return Err("the imagination horizon must be at least 1".into());
        }
        if self.img_stride == 0 {
            return Err("img_stride must be at least 1 (1 = every posterior state)".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.lambda) {
            return Err(format!(
                "γ {} and λ {} must lie in [0, 1]",
                self.gamma, self.lambda
            ));
        }
        Ok(())
    }
}
