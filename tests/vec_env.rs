//! VecEnv: N Crafter envs on worker threads equal the same envs stepped one by one,
//! including automatic resets, and bad action vectors are refused with clear errors.

mod common;
use common::textures;
use emerald_wgpu::envs::crafter::rng::Mt19937;
use emerald_wgpu::envs::crafter::{Crafter, CrafterConfig};
use emerald_wgpu::envs::{Env, VecEnv};

#[test]
fn vec_env_matches_sequential_envs_with_auto_reset() {
    let Some(tex) = textures() else { return };
    let n = 5;
    let make = |i: u64| {
        Crafter::new(
            CrafterConfig {
                seed: 40 + i,
                ..CrafterConfig::default()
            },
            tex.clone(),
        )
    };
    let envs: Vec<Box<dyn Env>> = (0..n).map(|i| Box::new(make(i)) as Box<dyn Env>).collect();
    let mut vec = VecEnv::new(envs, 2).expect("vec env");
    let mut seq: Vec<Crafter> = (0..n).map(make).collect();
    vec.reset().expect("reset");
    for (i, e) in seq.iter_mut().enumerate() {
        assert_eq!(e.reset(None), &vec.obs[i * 12288..(i + 1) * 12288]);
    }
    let mut policy = Mt19937::new(3);
    let mut dones = 0;
    for _ in 0..600 {
        let actions: Vec<usize> = (0..n).map(|_| policy.randint(17) as usize).collect();
        let steps = vec.step(&actions).expect("step");
        for (i, e) in seq.iter_mut().enumerate() {
            let (reward, done, last) = {
                let t = e.step(actions[i]);
                (t.reward, t.done, t.obs.to_vec())
            };
            assert_eq!((steps[i].reward, steps[i].done), (reward, done));
            assert_eq!(&vec.last_obs[i * 12288..(i + 1) * 12288], last.as_slice());
            if done {
                dones += 1;
                e.reset(None);
            }
            assert_eq!(&vec.obs[i * 12288..(i + 1) * 12288], e.obs());
        }
    }
    assert!(dones > 5, "auto resets happened ({dones})");
    let e = vec.step(&[0; 3]).expect_err("wrong count");
    assert!(e.to_string().contains("3 actions for 5 envs"), "{e}");
    let e = vec.step(&[0, 0, 17, 0, 0]).expect_err("bad action");
    assert!(e.to_string().contains("action 17"), "{e}");
}
