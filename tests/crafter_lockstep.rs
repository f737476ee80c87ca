//! Lockstep test: the native Crafter against the real crafter 1.8.3 (patched for a
//! deterministic despawn order, spec crafter.md §2.4) through `tools/crafter_reference.py`:
//! 20 seeds × 2000 random-policy steps with resets after every episode end, identical
//! observation bytes, semantic maps, rewards, dones, achievement counters, inventories and
//! positions at every step.
//!
//! Needs the project's Python environment (`tools/setup-python.sh` makes `.venv` with
//! crafter and numba); without it the test is skipped with a message, except under
//! `CI=true`, where it fails.

use emerald_wgpu::envs::Env;
use emerald_wgpu::envs::crafter::{Crafter, CrafterConfig, assets::Textures};
use md5::{Digest, Md5};
use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;

const SEEDS: u64 = 20;
const STEPS: usize = 2000;

fn python() -> Option<PathBuf> {
    let py = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    let ok = py.is_file()
        && Command::new(&py)
            .args(["-c", "import crafter"])
            .status()
            .is_ok_and(|s| s.success());
    if ok {
        return Some(py);
    }
    let msg = format!(
        "no Python with crafter at {} (run tools/setup-python.sh)",
        py.display()
    );
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("CI=true: {msg}");
    }
    eprintln!("SKIPPED: {msg}");
    None
}

fn hex(b: &[u8]) -> String {
    Md5::digest(b).iter().map(|x| format!("{x:02x}")).collect()
}

fn reference(py: &PathBuf, seeds: &[u64]) -> String {
    let mut cmd = Command::new(py);
    cmd.arg(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tools/crafter_reference.py"
    ))
    .arg("--steps")
    .arg(STEPS.to_string())
    .arg("--seeds");
    for s in seeds {
        cmd.arg(s.to_string());
    }
    let out = cmd.output().expect("run the reference harness");
    assert!(
        out.status.success(),
        "harness failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

fn replay(tex: &Arc<Textures>, text: &str) -> usize {
    let mut env: Option<Crafter> = None;
    let mut seed = 0;
    let mut steps = 0;
    let mut t = 0;
    for line in text.lines() {
        let f: Vec<&str> = line.split(' ').collect();
        match f[0] {
            "seed" => {
                seed = f[1].parse().expect("seed");
                env = Some(Crafter::new(
                    CrafterConfig {
                        seed,
                        ..CrafterConfig::default()
                    },
                    tex.clone(),
                ));
                t = 0;
            }
            "reset" => {
                let e = env.as_mut().expect("seed line first");
                let obs = hex(e.reset(None));
                assert_eq!(
                    obs, f[1],
                    "seed {seed}: observation after reset at step {t}"
                );
                assert_eq!(
                    hex(&e.semantic().expect("crafter has a semantic map")),
                    f[2],
                    "seed {seed}: semantic map after reset at step {t}"
                );
            }
            "step" => {
                let e = env.as_mut().expect("seed line first");
                let action: usize = f[1].parse().expect("action");
                let (obs, reward, done, info) = {
                    let tr = e.step(action);
                    (hex(tr.obs), tr.reward, tr.done, tr.info)
                };
                t += 1;
                steps += 1;
                let what = format!(
                    "seed {seed} step {t} (episode {}, action {action})",
                    e.episode()
                );
                let want_reward: f64 = f[2].parse().expect("reward");
                assert_eq!(
                    reward.to_bits(),
                    want_reward.to_bits(),
                    "{what}: reward {reward} vs {want_reward}"
                );
                assert_eq!(
                    done as u8,
                    f[3].parse::<u8>().expect("done"),
                    "{what}: done"
                );
                let ach: Vec<String> = info.achievements.iter().map(|v| v.to_string()).collect();
                assert_eq!(ach.join(","), f[6], "{what}: achievements");
                let inv: Vec<String> = info.inventory.iter().map(|v| v.to_string()).collect();
                assert_eq!(inv.join(","), f[7], "{what}: inventory");
                assert_eq!(
                    format!("{},{}", info.player_pos.0, info.player_pos.1),
                    f[8],
                    "{what}: position"
                );
                assert_eq!(
                    hex(&e.semantic().expect("crafter has a semantic map")),
                    f[5],
                    "{what}: semantic map"
                );
                assert_eq!(obs, f[4], "{what}: observation");
            }
            other => panic!("unexpected harness line `{other}`"),
        }
    }
    steps
}

#[test]
fn native_crafter_matches_the_patched_package_step_for_step() {
    let Some(py) = python() else { return };
    let tex = Arc::new(Textures::find(None).expect("textures (the venv has crafter)"));
    // Two harness processes at once (two cores), each replayed as it finishes.
    let seeds: Vec<u64> = (0..SEEDS).collect();
    let (a, b) = seeds.split_at(seeds.len() / 2);
    let (pa, pb) = (py.clone(), py.clone());
    let (a, b) = (a.to_vec(), b.to_vec());
    let ha = std::thread::spawn(move || reference(&pa, &a));
    let hb = std::thread::spawn(move || reference(&pb, &b));
    let mut total = 0;
    for h in [ha, hb] {
        let text = h.join().expect("harness thread");
        total += replay(&tex, &text);
    }
    assert_eq!(total, SEEDS as usize * STEPS);
}
