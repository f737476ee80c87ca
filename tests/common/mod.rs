//! Helpers shared by the environment tests.
#![allow(dead_code)]

use emerald_wgpu::envs::crafter::assets::Textures;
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
