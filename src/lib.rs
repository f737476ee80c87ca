//! emerald-wgpu: EMERALD on a small WGSL compute engine.
//!
//! Layers: [`engine`] (device, tensors, tape, ops, optimizer) and [`cpu`] (the plain reference
//! every kernel is tested against).

pub mod agent;
pub mod bench;
pub mod cpu;
pub mod engine;
pub mod envs;
pub mod error;
pub mod files;
pub mod model;
pub mod nn;
pub mod play;
pub mod replay;
pub mod trainer;

pub use engine::{AdapterChoice, Gpu, Tape, Tensor};
pub use error::{Error, Result};
