//! `emerald-wgpu train`: the training loop of spec §7.4 and §8 (acting with the cached
//! transformer step, replay, updates, logs, checkpoints, resume) and evaluation.

mod acting;
pub mod checkpoint;
pub mod config;
pub mod dream;
pub mod eval;
mod picture;
pub mod plot;
pub mod run;
pub mod state;

pub use config::{KEYS, PRESETS, TrainConfig, auto_preset};
pub use dream::dream;
pub use eval::{EvalPolicy, EvalReport, evaluate, evaluate_random};
pub use plot::{plot, plot_learning};
pub use run::TrainSummary;
pub use state::Trainer;
