//! `emerald-wgpu train`: the training loop of spec §7.4 and §8 (acting with the cached
//! transformer step, replay, updates, logs, checkpoints, resume) and evaluation.

pub(crate) mod acting;
pub mod checkpoint;
pub mod config;
pub mod dream;
mod eta;
pub mod eval;
pub mod picture;
pub mod plot;
pub mod run;
pub mod state;
pub mod video;

pub use config::{KEYS, PRESETS, TrainConfig, auto_preset};
pub use dream::{DreamFrames, dream, dream_frames};
pub use eval::{EvalPolicy, EvalReport, Video, evaluate, evaluate_random, evaluate_with_video};
pub use plot::{plot, plot_learning};
pub use run::{TrainSummary, batch_tensors};
pub use state::Trainer;
