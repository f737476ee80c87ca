//! The EMERALD world model (spec emerald.md §1–§6): configuration, encoder, decoder, latent
//! projection, action mixer, the temporal transformer with its TBTT memory, the MaskGIT
//! predictor (training and imagination decoding), reward and continue heads, the losses and
//! the training step.
//!
//! Departure from spec §5 recorded here: the MaskGIT token embedding is 40 wide per group
//! (32 × 40 + 256 = 1536 per position, the paper's appendix table) where the third-party
//! reimplementation uses 32 (1280).

pub mod cnn;
pub mod config;
pub mod heads;
pub mod maskgit;
pub mod tssm;
pub mod world_model;

pub use cnn::{Decoder, Encoder};
pub use config::WmConfig;
pub use heads::Previous;
pub use maskgit::MaskGit;
pub use tssm::{ActionMixer, LatentProjection, Memory, TemporalTransformer};
pub use world_model::{ActState, Batch, LossConfig, Losses, Posterior, WmForward, WorldModel};
