//! The training configuration: presets, `--set key=value` overrides and the `config.toml`
//! written into each run directory (a flat subset of TOML: `[section]` headers and
//! `key = value` lines, read back by `--config`).

use crate::agent::AgentConfig;
use crate::error::{Error, Result};
use crate::model::WmConfig;

/// Everything a run needs besides the adapter.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainConfig {
    pub preset: String,
    /// The `--env` value in canonical form (`crafter`, `crafter-py`, `atari:Breakout`).
    pub env: String,
    pub wm: WmConfig,
    pub agent: AgentConfig,
    /// Environments stepped together (16 in `paper`).
    pub envs: usize,
    /// World-model batch (B, T).
    pub batch: usize,
    pub seq: usize,
    /// Environment frames collected between two updates (16 in `paper`: one step of 16 envs).
    pub frames_per_update: usize,
    /// Frames collected with uniform random actions before the first update.
    pub prefill: usize,
    /// Replay capacity in frames (1 M in `paper`).
    pub replay: usize,
    /// Environment frames in total.
    pub steps: u64,
    pub seed: u64,
    /// Updates between checkpoints; evaluation every `eval_every` updates (0: never) over
    /// `eval_episodes` episodes; a metrics line every `log_every` updates.
    pub checkpoint_every: u64,
    pub eval_every: u64,
    pub eval_episodes: usize,
    pub log_every: u64,
    /// Crafter's episode limit (10 000 steps, the paper's `time_limit_eval`).
    pub episode_length: u64,
    /// The kernel variants the run computes with (`family.class=variant,…`, see
    /// `engine::variants`): empty until the run starts, then recorded, so `--resume`
    /// uses exactly these and stays bit-identical.
    pub kernels: String,
}

/// The presets `--preset` names.
pub const PRESETS: &[&str] = &["paper", "small", "tiny"];

/// A 64×64 world model small enough for end-to-end tests on lavapipe.
fn tiny_wm() -> WmConfig {
    WmConfig {
        image: 64,
        channels: vec![4, 4, 8, 8],
        grid: 4,
        groups: 4,
        classes: 4,
        proj_channels: 4,
        width: 16,
        blocks: 1,
        heads: 2,
        ffn: 32,
        context: 8,
        mask_width: 8,
        mask_blocks: 1,
        mask_heads: 2,
        mask_ffn: 16,
        token_embed: 3,
        head_width: 16,
        head_layers: 1,
        ..WmConfig::tiny()
    }
}

impl TrainConfig {
    /// `paper`: the paper's configuration (spec §8). `small`: the `cpu` world model with a
    /// batch and imagination a CPU adapter updates in seconds. `tiny`: for tests.
    pub fn preset(name: &str) -> Result<TrainConfig> {
        let agent = AgentConfig::paper();
        let cfg = match name {
            "paper" => TrainConfig {
                preset: name.into(),
                env: "crafter".into(),
                wm: WmConfig::paper(),
                agent,
                envs: 16,
                batch: 16,
                seq: 64,
                frames_per_update: 16,
                prefill: 16 * 64,
                replay: 1_000_000,
                steps: 10_000_000,
                seed: 0,
                checkpoint_every: 2_000,
                eval_every: 25_000,
                eval_episodes: 256,
                log_every: 100,
                episode_length: 10_000,
                kernels: String::new(),
            },
            // Two hours on a 2-core CPU adapter are ~1 000 updates: a higher replay ratio
            // than the paper's model size allows (64 trained frames per 8 collected) and
            // actor/critic steps of 1e-4 instead of 3e-5, so they move within that budget.
            "small" => TrainConfig {
                preset: name.into(),
                env: "crafter".into(),
                wm: WmConfig::cpu(),
                agent: {
                    let mut a = agent;
                    a.actor_adam.lr = 1e-4;
                    a.critic_adam.lr = 1e-4;
                    a
                },
                envs: 4,
                batch: 4,
                seq: 16,
                frames_per_update: 8,
                prefill: 1_024,
                replay: 100_000,
                steps: 100_000,
                seed: 0,
                checkpoint_every: 100,
                eval_every: 500,
                eval_episodes: 16,
                log_every: 10,
                episode_length: 10_000,
                kernels: String::new(),
            },
            "tiny" => TrainConfig {
                preset: name.into(),
                env: "crafter".into(),
                wm: tiny_wm(),
                agent: AgentConfig {
                    horizon: 4,
                    ..agent
                },
                envs: 2,
                batch: 2,
                seq: 8,
                frames_per_update: 4,
                prefill: 32,
                replay: 2_000,
                steps: 200,
                seed: 0,
                checkpoint_every: 10,
                eval_every: 0,
                eval_episodes: 2,
                log_every: 5,
                episode_length: 10_000,
                kernels: String::new(),
            },
            other => {
                return Err(Error::Invalid(format!(
                    "unknown preset `{other}`; choose one of auto, {}",
                    PRESETS.join(", ")
                )));
            }
        };
        Ok(cfg)
    }

    /// Sets one value by its key (`steps`, `agent.horizon`, `wm.width`, …); the error lists
    /// the keys.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let bad = |e: String| Error::Invalid(format!("--set {key}={value}: {e}"));
        macro_rules! num {
            ($field:expr) => {{
                $field = value
                    .trim()
                    .parse()
                    .map_err(|e| bad(format!("not a valid number ({e})")))?;
            }};
        }
        match key {
            "envs" => num!(self.envs),
            "batch" => num!(self.batch),
            "seq" => num!(self.seq),
            "frames_per_update" => num!(self.frames_per_update),
            "prefill" => num!(self.prefill),
            "replay" => num!(self.replay),
            "steps" => num!(self.steps),
            "seed" => num!(self.seed),
            "checkpoint_every" => num!(self.checkpoint_every),
            "eval_every" => num!(self.eval_every),
            "eval_episodes" => num!(self.eval_episodes),
            "log_every" => num!(self.log_every),
            "episode_length" => num!(self.episode_length),
            "preset" => self.preset = value.trim().trim_matches('"').to_string(),
            "kernels" => {
                let v = value.trim().trim_matches('"');
                crate::engine::variants::parse_choices(v, "kernels")?;
                self.kernels = v.to_string();
            }
            "env" => self.env = crate::envs::EnvSpec::parse(value.trim().trim_matches('"'))?.name(),
            "agent.horizon" => num!(self.agent.horizon),
            "agent.img_stride" => num!(self.agent.img_stride),
            "agent.mask_steps" => num!(self.agent.mask_steps),
            "agent.gamma" => num!(self.agent.gamma),
            "agent.lambda" => num!(self.agent.lambda),
            "agent.entropy" => num!(self.agent.entropy),
            "agent.slow_reg" => num!(self.agent.slow_reg),
            "agent.slow_rate" => num!(self.agent.slow_rate),
            "agent.unimix" => num!(self.agent.unimix),
            "agent.wm_lr" => num!(self.agent.wm_adam.lr),
            "agent.actor_lr" => num!(self.agent.actor_adam.lr),
            "agent.critic_lr" => num!(self.agent.critic_adam.lr),
            "wm.actions" => num!(self.wm.actions),
            "wm.width" => num!(self.wm.width),
            "wm.blocks" => num!(self.wm.blocks),
            "wm.heads" => num!(self.wm.heads),
            "wm.ffn" => num!(self.wm.ffn),
            "wm.context" => num!(self.wm.context),
            "wm.dropout" => num!(self.wm.dropout),
            "wm.mask_blocks" => num!(self.wm.mask_blocks),
            _ => {
                return Err(Error::Invalid(format!(
                    "unknown configuration key `{key}`; keys: {}",
                    KEYS.join(", ")
                )));
            }
        }
        Ok(())
    }

    /// Crafter's episode limit as envs take it (`episode_length` 0: none).
    pub fn episode_limit(&self) -> Option<u64> {
        (self.episode_length > 0).then_some(self.episode_length)
    }

    /// Checks the values fit together; the message names the offending ones.
    pub fn validate(&self) -> Result<()> {
        let err = |m: String| Err(Error::Invalid(format!("configuration: {m}")));
        self.wm
            .validate()
            .map_err(|m| Error::Invalid(format!("configuration: {m}")))?;
        self.agent
            .validate()
            .map_err(|m| Error::Invalid(format!("configuration: {m}")))?;
        if self.wm.image != 64 {
            return err(format!(
                "Crafter frames are 64×64; the world model's image is {}",
                self.wm.image
            ));
        }
        if self.envs == 0 || self.batch == 0 || self.seq == 0 || self.frames_per_update == 0 {
            return err("envs, batch, seq and frames_per_update must be at least 1".into());
        }
        if self.replay < self.envs * self.seq {
            return err(format!(
                "replay {} must hold a window of seq = {} for each of the {} envs",
                self.replay, self.seq, self.envs
            ));
        }
        if self.checkpoint_every == 0 || self.log_every == 0 {
            return err("checkpoint_every and log_every must be at least 1".into());
        }
        Ok(())
    }

    /// The configuration as the flat TOML that `--config` reads back.
    pub fn to_toml(&self) -> String {
        let a = &self.agent;
        let w = &self.wm;
        format!(
            "# emerald-wgpu training configuration (resolved)\n\
             preset = \"{}\"\nenv = \"{}\"\nenvs = {}\nbatch = {}\nseq = {}\nframes_per_update = {}\n\
             prefill = {}\nreplay = {}\nsteps = {}\nseed = {}\ncheckpoint_every = {}\n\
             eval_every = {}\neval_episodes = {}\nlog_every = {}\nepisode_length = {}\n\
             kernels = \"{}\"\n\n\
             [agent]\nhorizon = {}\nimg_stride = {}\nmask_steps = {}\ngamma = {}\nlambda = {}\n\
             entropy = {}\nslow_reg = {}\nslow_rate = {}\nunimix = {}\nwm_lr = {}\n\
             actor_lr = {}\ncritic_lr = {}\n\n\
             [wm]\nactions = {}\nwidth = {}\nblocks = {}\nheads = {}\nffn = {}\ncontext = {}\ndropout = {}\n\
             mask_blocks = {}\n",
            self.preset,
            self.env,
            self.envs,
            self.batch,
            self.seq,
            self.frames_per_update,
            self.prefill,
            self.replay,
            self.steps,
            self.seed,
            self.checkpoint_every,
            self.eval_every,
            self.eval_episodes,
            self.log_every,
            self.episode_length,
            self.kernels,
            a.horizon,
            a.img_stride,
            a.mask_steps,
            a.gamma,
            a.lambda,
            a.entropy,
            a.slow_reg,
            a.slow_rate,
            a.unimix,
            a.wm_adam.lr,
            a.actor_adam.lr,
            a.critic_adam.lr,
            w.actions,
            w.width,
            w.blocks,
            w.heads,
            w.ffn,
            w.context,
            w.dropout,
            w.mask_blocks,
        )
    }

    /// Reads a configuration file: the preset it names (else `base`), then every key in it.
    pub fn from_toml(text: &str, base: &str) -> Result<TrainConfig> {
        let mut pairs = Vec::new();
        let mut section = String::new();
        for (no, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            if let Some(s) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = s.trim().to_string();
                continue;
            }
            let (k, v) = line.split_once('=').ok_or_else(|| {
                Error::Invalid(format!(
                    "config line {}: `{raw}` is not `key = value`",
                    no + 1
                ))
            })?;
            let key = if section.is_empty() {
                k.trim().to_string()
            } else {
                format!("{section}.{}", k.trim())
            };
            pairs.push((key, v.trim().to_string()));
        }
        let preset = pairs
            .iter()
            .find(|(k, _)| k == "preset")
            .map(|(_, v)| v.trim_matches('"').to_string())
            .unwrap_or_else(|| base.to_string());
        let mut cfg = TrainConfig::preset(&preset)?;
        for (k, v) in &pairs {
            cfg.set(k, v)?;
        }
        Ok(cfg)
    }
}

/// Every key `set` takes.
pub const KEYS: &[&str] = &[
    "env",
    "envs",
    "batch",
    "seq",
    "frames_per_update",
    "prefill",
    "replay",
    "steps",
    "seed",
    "checkpoint_every",
    "eval_every",
    "eval_episodes",
    "log_every",
    "episode_length",
    "kernels",
    "agent.horizon",
    "agent.img_stride",
    "agent.mask_steps",
    "agent.gamma",
    "agent.lambda",
    "agent.entropy",
    "agent.slow_reg",
    "agent.slow_rate",
    "agent.unimix",
    "agent.wm_lr",
    "agent.actor_lr",
    "agent.critic_lr",
    "wm.actions",
    "wm.width",
    "wm.blocks",
    "wm.heads",
    "wm.ffn",
    "wm.context",
    "wm.dropout",
    "wm.mask_blocks",
];

/// The preset `auto` picks: `paper` on a discrete GPU, `small` elsewhere.
pub fn auto_preset(device: wgpu::DeviceType) -> &'static str {
    if device == wgpu::DeviceType::DiscreteGpu {
        "paper"
    } else {
        "small"
    }
}
