//! Crafter test vectors of spec crafter.md §1.5 and §2.2: world seeds, material maps and the
//! reset observation for seeds 0 and 1, and the world statistics of seed 0.

use emerald_wgpu::envs::Env;
mod common;
use common::textures;
use emerald_wgpu::envs::crafter::{Crafter, CrafterConfig, data, world::Kind};
use md5::{Digest, Md5};

fn hex(b: &[u8]) -> String {
    let d = Md5::digest(b);
    d.iter().map(|x| format!("{x:02x}")).collect()
}

#[test]
fn material_maps_and_reset_observations_match_the_package() {
    let Some(tex) = textures() else { return };
    for (seed, mat_md5, obs_md5) in [
        (
            0,
            "aeae4ebcfe9881919da12e047fb5af8f",
            "a84c10b417ea6cf580fdfe8cf31389a8",
        ),
        (
            1,
            "c9feb193f3a5fc267410e3c8d06545e1",
            "1160b9fc0576b6c96012e3811c96f78d",
        ),
    ] {
        let mut env = Crafter::new(
            CrafterConfig {
                seed,
                ..CrafterConfig::default()
            },
            tex.clone(),
        );
        let obs = env.reset(None).to_vec();
        assert_eq!(
            hex(&env.world().mat),
            mat_md5,
            "material map of seed {seed}"
        );
        assert_eq!(hex(&obs), obs_md5, "reset observation of seed {seed}");
    }
}

#[test]
fn seed_zero_world_counts_match_the_spec() {
    let Some(tex) = textures() else { return };
    let mut env = Crafter::new(CrafterConfig::default(), tex);
    env.reset(Some(0));
    let w = env.world();
    let count = |m: u8| w.mat.iter().filter(|&&x| x == m).count();
    use data::mat::*;
    assert_eq!(
        [
            count(WATER),
            count(GRASS),
            count(STONE),
            count(PATH),
            count(SAND),
            count(TREE),
            count(LAVA),
            count(COAL),
            count(IRON),
            count(DIAMOND)
        ],
        [232, 2322, 613, 449, 122, 259, 25, 58, 13, 3]
    );
    let kinds: Vec<&Kind> = w.objects.iter().flatten().map(|o| &o.kind).collect();
    let cows = kinds.iter().filter(|k| matches!(k, Kind::Cow)).count();
    let zombies = kinds
        .iter()
        .filter(|k| matches!(k, Kind::Zombie { .. }))
        .count();
    let skeletons = kinds
        .iter()
        .filter(|k| matches!(k, Kind::Skeleton { .. }))
        .count();
    assert_eq!((cows, zombies, skeletons), (44, 18, 7));
    assert_eq!(w.chunks.len(), 28, "registered chunks");
}

#[test]
fn a_bad_assets_folder_is_a_clear_error() {
    let dir = std::env::temp_dir().join("emerald-no-textures-here");
    let _ = std::fs::create_dir_all(&dir);
    let e = emerald_wgpu::envs::crafter::assets::find_assets(Some(&dir)).expect_err("no textures");
    assert!(
        e.contains("no Crafter textures there") && e.contains("grass.png"),
        "{e}"
    );
}
