//! The compute engine: device, pooled tensors, recorded dispatches, tape, ops, optimizer.

pub mod backends;
pub mod check;
pub mod device;
pub mod gpu;
pub mod half;
pub mod kernels;
pub mod ops;
pub mod optim;
pub mod params;
pub mod pool;
pub mod rng;
pub mod selftest;
pub mod tape;
pub mod tensor;
pub mod tune;
pub mod variants;

pub use device::AdapterChoice;
pub use gpu::{ExecStats, Gpu, KernelTime};
pub use pool::PoolStats;
pub use tape::Tape;
pub use tensor::Tensor;
