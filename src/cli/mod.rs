//! Each command's body: `train`, `eval`, `dream`, `play`, `plot`, `info`, `crafter`, and the
//! commands that check and measure an adapter (`selftest`, `kernels`, `bench`). The
//! argument structs and the dispatch are in `main.rs`.

pub mod bench;
pub mod crafter;
pub mod dream;
pub mod eval;
pub mod info;
pub mod kernels;
pub mod play;
pub mod plot;
pub mod selftest;
pub mod train;

use emerald_wgpu::Result;
use std::path::PathBuf;

/// `--checkpoint FILE`, else the checkpoint of `--run-dir DIR`, else the error `missing`.
pub(crate) fn checkpoint_file(
    checkpoint: Option<PathBuf>,
    run_dir: Option<PathBuf>,
    missing: &str,
) -> Result<PathBuf> {
    match (checkpoint, run_dir) {
        (Some(f), _) => Ok(f),
        (None, Some(d)) => Ok(emerald_wgpu::trainer::checkpoint::path(&d)),
        (None, None) => Err(emerald_wgpu::Error::Invalid(missing.into())),
    }
}
