//! Helpers shared by the environment tests.
#![allow(dead_code)]

use emerald_wgpu::envs::crafter::assets::Textures;
use std::path::Path;
use std::sync::Arc;

/// Crafter's textures, or `None` with a printed reason; under `CI=true` missing ones fail.
pub fn textures() -> Option<Arc<Textures>> {
    match Textures::find(None) {
        Ok(t) => Some(Arc::new(t)),
        Err(e) => {
            if std::env::var("CI").is_ok_and(|v| v == "true") {
                panic!("CI=true and no Crafter textures: {e}");
            }
            eprintln!("SKIPPED: {e}");
            None
        }
    }
}

/// Whether this machine has a GPU adapter for the tests that run the binary; a missing one
/// prints `SKIPPED` with the reason, or fails under `CI=true`.
pub fn adapter_ready() -> bool {
    match emerald_wgpu::Gpu::from_arg(None) {
        Ok(_) => true,
        Err(e) if std::env::var("CI").is_ok_and(|v| v == "true") => panic!("CI=true: {e}"),
        Err(e) => {
            eprintln!("SKIPPED: no GPU adapter ({e})");
            false
        }
    }
}

/// `adapter_ready`, and Crafter's textures too (training and evaluation need them).
pub fn trainer_ready() -> bool {
    textures().is_some() && adapter_ready()
}

/// Every tensor of a checkpoint file (name, bytes), sorted by name: two runs are
/// bit-identical when these are equal.
pub fn checkpoint_tensors(path: &Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).expect("read checkpoint");
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("parse checkpoint");
    let mut v: Vec<(String, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.data().to_vec()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}
