//! The training configuration: presets, `--set key=value` overrides and the `config.toml`
//! written into each run directory (TOML through `toml` + serde: top-level keys, then the
//! `[agent]` and `[wm]` tables; read back by `--config` and `--resume`).

use crate::agent::AgentConfig;
use crate::error::{Error, Result};
use crate::model::WmConfig;
use serde::{Deserialize, Serialize};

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
    /// How the reward and continue heads' output biases start: `zero` (the paper's
    /// zero-initialised reward output) or `prefill` (the marginals of the replay when the
    /// first update starts: `WorldModel::init_head_biases`).
    pub head_init: String,
}

/// The values `head_init` takes.
pub const HEAD_INITS: &[&str] = &["zero", "prefill"];

/// The presets `--preset` names.
pub const PRESETS: &[&str] = &["paper", "small", "tiny", "learn"];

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

/// The world model of the `learn` preset: `tiny`'s layout with stage widths 8, 8, 16, 16
/// and no residual blocks (the 64×64 convolutions are most of an update's time on a CPU
/// adapter, and the tasks' frames are flat shapes), a transformer twice as wide with the
/// 16-step context `memory` needs (its cue lies 8 steps back), heads 128 wide (a zero-
/// initialised 255-bin output over a 32-wide hidden layer moved its logits ~4× slower).
fn learn_wm() -> WmConfig {
    WmConfig {
        channels: vec![8, 8, 16, 16],
        res_blocks: 0,
        width: 32,
        heads: 2,
        ffn: 64,
        context: 16,
        head_width: 128,
        ..tiny_wm()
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
                head_init: "zero".into(),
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
                head_init: "zero".into(),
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
                head_init: "zero".into(),
            },
            // The learning tasks (identity, catch, memory): learned from pixels in minutes
            // on a CPU adapter (README, "Does it learn?"). Where it departs from the spec's
            // constants, it is for that budget: higher learning rates, a short horizon.
            "learn" => TrainConfig {
                preset: name.into(),
                env: "identity".into(),
                wm: learn_wm(),
                agent: {
                    let mut a = AgentConfig {
                        horizon: 8,
                        slow_rate: 0.1,
                        ..agent
                    };
                    // The actor at 1e-4 (the `small` preset's): at 1e-3 its policy drifted
                    // to a low entropy on noise before the world model's rewards carried a
                    // signal (BENCHMARKS.md, learning tasks).
                    a.wm_adam.lr = 2e-3;
                    a.actor_adam.lr = 1e-4;
                    a.critic_adam.lr = 1e-3;
                    a
                },
                envs: 4,
                batch: 4,
                seq: 16,
                frames_per_update: 4,
                prefill: 256,
                replay: 20_000,
                // 256 updates after the prefill: about five minutes each on lavapipe here.
                steps: 1_280,
                seed: 0,
                checkpoint_every: 100,
                eval_every: 0,
                eval_episodes: 16,
                log_every: 5,
                episode_length: 0,
                kernels: String::new(),
                head_init: "zero".into(),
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

    /// Sets one value by its key (`steps`, `agent.horizon`, `wm.width`, …) from its text as
    /// a TOML value would read (a bare word is a string); the error lists the keys.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        if !KEYS.contains(&key) {
            return Err(Error::Invalid(format!(
                "unknown configuration key `{key}`; keys: {}",
                key_list()
            )));
        }
        let bad = |e: String| {
            Error::Invalid(format!(
                "--set {key}={value}: {e} (`{key}` takes: {})",
                type_of(key)
            ))
        };
        let v = format!("v = {value}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.trim().trim_matches('"').to_string()));
        let mut doc = toml::Table::new();
        match key.split_once('.') {
            Some((section, name)) => {
                let mut t = toml::Table::new();
                t.insert(name.to_string(), v);
                doc.insert(section.to_string(), toml::Value::Table(t));
            }
            None => {
                doc.insert(key.to_string(), v);
            }
        }
        let file: ConfigFile = toml::Value::Table(doc)
            .try_into()
            .map_err(|e: toml::de::Error| bad(e.message().to_string()))?;
        // On a copy: a value refused after the file's keys are applied leaves `self` as it was.
        let mut next = self.clone();
        file.apply(&mut next).map_err(|e| match e {
            Error::Invalid(m) => bad(m),
            other => other,
        })?;
        *self = next;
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

    /// The configuration as the TOML that `--config` reads back.
    pub fn to_toml(&self) -> String {
        let body = toml::to_string(&ConfigFile::of(self))
            .unwrap_or_else(|e| format!("# could not write the configuration: {e}\n"));
        format!("# emerald-wgpu training configuration (resolved)\n{body}")
    }

    /// Reads a configuration file: the preset it names (else `base`), then every key in it.
    /// A key it does not know, or a value of the wrong type, is an error naming the line and
    /// listing the keys.
    pub fn from_toml(text: &str, base: &str) -> Result<TrainConfig> {
        let file: ConfigFile = toml::from_str(text).map_err(|e| {
            Error::Invalid(format!(
                "configuration file: {}\nkeys: {}",
                e.to_string().trim_end(),
                key_list()
            ))
        })?;
        let within = |e: Error| match e {
            Error::Invalid(m) => Error::Invalid(format!("configuration file: {m}")),
            other => other,
        };
        let mut cfg =
            TrainConfig::preset(file.preset.as_deref().unwrap_or(base)).map_err(within)?;
        file.apply(&mut cfg).map_err(within)?;
        Ok(cfg)
    }
}

/// An `f32` as a TOML number written with its shortest decimal (`0.0003`, not
/// `0.0003000000142`); reads integers too.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(transparent)]
struct Number(f32);

impl Serialize for Number {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_f64(self.0.to_string().parse().unwrap_or(self.0 as f64))
    }
}

/// The file form of a configuration, written once here: each key, its type and the field
/// it sets. Every key is optional (a missing one keeps the preset's value); an unknown key
/// is refused. `KEYS` and the key list in errors come from the same table.
macro_rules! config_file {
    (
        top { $($k:ident: $t:ty => $($p:ident).+;)* }
        agent { $($ak:ident: $at:ty => $($ap:ident).+;)* }
        wm { $($wk:ident: $wt:ty => $($wp:ident).+;)* }
    ) => {
        #[derive(Debug, Default, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        struct ConfigFile {
            preset: Option<String>,
            $($k: Option<$t>,)*
            agent: Option<AgentFile>,
            wm: Option<WmFile>,
        }

        #[derive(Debug, Default, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        struct AgentFile {
            $($ak: Option<$at>,)*
        }

        #[derive(Debug, Default, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        struct WmFile {
            $($wk: Option<$wt>,)*
        }

        impl ConfigFile {
            /// Every key of `cfg`.
            fn of(cfg: &TrainConfig) -> ConfigFile {
                let c = cfg.clone();
                ConfigFile {
                    preset: Some(c.preset),
                    $($k: Some(<$t>::from(c $(.$p)+)),)*
                    agent: Some(AgentFile { $($ak: Some(<$at>::from(c $(.$ap)+)),)* }),
                    wm: Some(WmFile { $($wk: Some(<$wt>::from(c $(.$wp)+)),)* }),
                }
            }

            /// Sets the keys present in the file on `cfg`.
            fn apply(self, cfg: &mut TrainConfig) -> Result<()> {
                if let Some(v) = self.preset {
                    cfg.preset = v;
                }
                $(if let Some(v) = self.$k {
                    cfg $(.$p)+ = v.into();
                })*
                if let Some(a) = self.agent {
                    $(if let Some(v) = a.$ak {
                        cfg $(.$ap)+ = v.into();
                    })*
                }
                if let Some(w) = self.wm {
                    $(if let Some(v) = w.$wk {
                        cfg $(.$wp)+ = v.into();
                    })*
                }
                // The two strings with a grammar of their own: checked as `--env` and
                // `--kernels` are.
                cfg.env = crate::envs::EnvSpec::parse(&cfg.env)?.name();
                crate::engine::variants::parse_choices(&cfg.kernels, "kernels")?;
                if !HEAD_INITS.contains(&cfg.head_init.as_str()) {
                    return Err(Error::Invalid(format!(
                        "head_init `{}`: choose one of {}",
                        cfg.head_init,
                        HEAD_INITS.join(", ")
                    )));
                }
                Ok(())
            }
        }

        /// Every key `set` and the configuration file take.
        pub const KEYS: &[&str] = &[
            "preset",
            $(stringify!($k),)*
            $(concat!("agent.", stringify!($ak)),)*
            $(concat!("wm.", stringify!($wk)),)*
        ];

        /// The type of each of `KEYS`, in the same order.
        const KEY_TYPES: &[&str] = &[
            "String",
            $(stringify!($t),)*
            $(stringify!($at),)*
            $(stringify!($wt),)*
        ];
    };
}

impl From<f32> for Number {
    fn from(v: f32) -> Number {
        Number(v)
    }
}

impl From<Number> for f32 {
    fn from(v: Number) -> f32 {
        v.0
    }
}

config_file! {
    top {
        env: String => env;
        envs: usize => envs;
        batch: usize => batch;
        seq: usize => seq;
        frames_per_update: usize => frames_per_update;
        prefill: usize => prefill;
        replay: usize => replay;
        steps: u64 => steps;
        seed: u64 => seed;
        checkpoint_every: u64 => checkpoint_every;
        eval_every: u64 => eval_every;
        eval_episodes: usize => eval_episodes;
        log_every: u64 => log_every;
        episode_length: u64 => episode_length;
        kernels: String => kernels;
        head_init: String => head_init;
    }
    agent {
        horizon: usize => agent.horizon;
        img_stride: usize => agent.img_stride;
        mask_steps: usize => agent.mask_steps;
        gamma: Number => agent.gamma;
        lambda: Number => agent.lambda;
        entropy: Number => agent.entropy;
        slow_reg: Number => agent.slow_reg;
        slow_rate: Number => agent.slow_rate;
        unimix: Number => agent.unimix;
        actor_wait: u64 => agent.actor_wait;
        wm_lr: Number => agent.wm_adam.lr;
        actor_lr: Number => agent.actor_adam.lr;
        critic_lr: Number => agent.critic_adam.lr;
    }
    wm {
        actions: usize => wm.actions;
        width: usize => wm.width;
        blocks: usize => wm.blocks;
        heads: usize => wm.heads;
        ffn: usize => wm.ffn;
        context: usize => wm.context;
        dropout: Number => wm.dropout;
        mask_width: usize => wm.mask_width;
        mask_blocks: usize => wm.mask_blocks;
        mask_heads: usize => wm.mask_heads;
        mask_ffn: usize => wm.mask_ffn;
        rec_scale: Number => wm.rec_scale;
        mask_scale: Number => wm.mask_scale;
        reward_prev: bool => wm.reward_prev;
        free_nats_tokens: usize => wm.free_nats_tokens;
    }
}

/// The kind of value a key takes, in words: `integer`, `number` or `string`.
fn type_of(key: &str) -> &'static str {
    match KEYS.iter().position(|k| *k == key).map(|i| KEY_TYPES[i]) {
        Some("usize" | "u64") => "integer",
        Some("Number") => "number",
        Some("bool") => "true or false",
        _ => "string",
    }
}

/// `KEYS` with their types, for error messages: `envs (integer), agent.gamma (number), …`.
fn key_list() -> String {
    KEYS.iter()
        .map(|k| format!("{k} ({})", type_of(k)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The preset `auto` picks: `paper` on a discrete GPU, `small` elsewhere.
pub fn auto_preset(device: wgpu::DeviceType) -> &'static str {
    if device == wgpu::DeviceType::DiscreteGpu {
        "paper"
    } else {
        "small"
    }
}
