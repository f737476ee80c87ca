//! `emerald-wgpu train`: the training loop of spec §7.4 and §8 (acting with the cached
//! transformer step, replay, updates, logs, checkpoints, resume) and evaluation.

pub mod checkpoint;
pub mod config;
pub mod dream;
pub mod eval;
pub mod plot;
pub mod run;

pub use config::{KEYS, PRESETS, TrainConfig, auto_preset};
pub use dream::dream;
pub use eval::{EvalPolicy, EvalReport, evaluate, evaluate_random};
pub use plot::plot;
pub use run::{TrainSummary, Trainer};
