//! `emerald-wgpu crafter`: the native Crafter under a uniform random policy — speed and
//! episode statistics.

use crate::CrafterArgs;
use emerald_wgpu::{Error, Result};

pub fn run(a: CrafterArgs) -> Result<()> {
    let CrafterArgs {
        seed,
        steps,
        envs,
        threads,
        length,
        crafter_assets,
    } = a;
    let assets = crafter_assets.as_deref();
    use emerald_wgpu::envs::VecEnv;
    use emerald_wgpu::envs::crafter::{assets::Textures, data, rng::Mt19937};
    use std::sync::Arc;
    if envs == 0 {
        return Err(Error::Invalid("--envs must be at least 1".into()));
    }
    let tex = Arc::new(Textures::find(assets).map_err(Error::Invalid)?);
    let threads = threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let length = (length > 0).then_some(length);
    let list = emerald_wgpu::envs::make::native_crafters(&tex, seed, envs, length);
    let mut vec = VecEnv::new(list, threads)?;
    println!("textures: {}", tex.dir.display());
    println!(
        "{envs} env(s) on {} thread(s), seed {seed}, {steps} steps",
        threads.min(envs)
    );
    vec.reset()?;
    let mut policy = Mt19937::new(seed as u32);
    let mut unlocked_eps = [0u64; data::NUM_ACHIEVEMENTS];
    let (mut episodes, mut ep_len_sum, mut ret_sum) = (0u64, 0u64, 0.0f64);
    let mut cur_len = vec![0u64; envs];
    let mut cur_ret = vec![0.0f64; envs];
    let t0 = std::time::Instant::now();
    let mut done_steps = 0u64;
    let mut next_report = 1.0;
    while done_steps < steps {
        let actions: Vec<usize> = (0..envs).map(|_| policy.randint(17) as usize).collect();
        for (i, s) in vec.step(&actions)?.into_iter().enumerate() {
            cur_len[i] += 1;
            cur_ret[i] += s.reward;
            if s.done {
                episodes += 1;
                ep_len_sum += cur_len[i];
                ret_sum += cur_ret[i];
                for (a, &c) in s.info.achievements.iter().enumerate() {
                    unlocked_eps[a] += (c > 0) as u64;
                }
                cur_len[i] = 0;
                cur_ret[i] = 0.0;
            }
        }
        done_steps += envs as u64;
        let secs = t0.elapsed().as_secs_f64();
        if secs >= next_report {
            eprintln!(
                "  {done_steps} steps, {episodes} episodes, {:.0} steps/s",
                done_steps as f64 / secs
            );
            next_report += 1.0;
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "{done_steps} steps in {secs:.2} s: {:.0} steps/s (resets included)",
        done_steps as f64 / secs
    );
    if episodes > 0 {
        let rates: Vec<f64> = unlocked_eps
            .iter()
            .map(|&u| 100.0 * u as f64 / episodes as f64)
            .collect();
        let score =
            (rates.iter().map(|r| (1.0 + r).ln()).sum::<f64>() / rates.len() as f64).exp() - 1.0;
        println!(
            "{episodes} episodes: mean length {:.1}, mean return {:.2}, Crafter score {score:.2} %",
            ep_len_sum as f64 / episodes as f64,
            ret_sum / episodes as f64
        );
        for (name, r) in data::ACHIEVEMENT_NAMES.iter().zip(&rates) {
            if *r > 0.0 {
                println!("  {name:<20} {r:6.2} %");
            }
        }
    }
    Ok(())
}
