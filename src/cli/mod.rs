//! The commands that check and measure an adapter: `selftest`, `kernels`, `bench`.

pub mod bench;
pub mod kernels;
pub mod selftest;
