//! Statistics of the native Crafter against the stock package's (spec crafter.md §1.3 and
//! §3.2, measured there on crafter 1.8.3): world generation over 200 worlds (seeds
//! 1000–1199) and 500 random-policy episodes, each within 3 standard errors.

mod common;
use common::textures;
use emerald_wgpu::envs::Env;
use emerald_wgpu::envs::crafter::data::{ACHIEVEMENT_NAMES, mat};
use emerald_wgpu::envs::crafter::rng::Mt19937;
use emerald_wgpu::envs::crafter::world::Kind;
use emerald_wgpu::envs::crafter::{Crafter, CrafterConfig};

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, var.sqrt())
}

#[test]
fn world_generation_statistics_over_200_worlds() {
    let Some(tex) = textures() else { return };
    // (what, reference mean, reference sd) from spec §1.3 (seeds 1000–1199).
    let reference: [(&str, f64, f64); 14] = [
        ("water", 883.3, 240.5),
        ("grass", 1756.9, 268.7),
        ("stone", 582.1, 148.8),
        ("path", 348.8, 125.6),
        ("sand", 231.7, 57.4),
        ("tree", 189.4, 37.6),
        ("lava", 32.4, 18.4),
        ("coal", 50.9, 16.6),
        ("iron", 17.3, 7.9),
        ("diamond", 3.2, 1.8),
        ("cows", 25.9, 6.5),
        ("zombies", 15.0, 4.3),
        ("skeletons", 9.9, 4.6),
        ("chunks", 24.1, 3.0),
    ];
    let mut values: Vec<Vec<f64>> = vec![Vec::new(); reference.len()];
    for seed in 1000..1200 {
        let mut env = Crafter::new(
            CrafterConfig {
                seed,
                ..CrafterConfig::default()
            },
            tex.clone(),
        );
        env.reset(None);
        let w = env.world();
        let count = |m: u8| w.mat.iter().filter(|&&x| x == m).count() as f64;
        let kinds: Vec<&Kind> = w.objects.iter().flatten().map(|o| &o.kind).collect();
        let objs = |f: fn(&Kind) -> bool| kinds.iter().filter(|k| f(k)).count() as f64;
        let row = [
            count(mat::WATER),
            count(mat::GRASS),
            count(mat::STONE),
            count(mat::PATH),
            count(mat::SAND),
            count(mat::TREE),
            count(mat::LAVA),
            count(mat::COAL),
            count(mat::IRON),
            count(mat::DIAMOND),
            objs(|k| matches!(k, Kind::Cow)),
            objs(|k| matches!(k, Kind::Zombie { .. })),
            objs(|k| matches!(k, Kind::Skeleton { .. })),
            w.chunks.len() as f64,
        ];
        for (v, x) in values.iter_mut().zip(row) {
            v.push(x);
        }
    }
    for ((what, ref_mean, ref_sd), v) in reference.iter().zip(&values) {
        let (m, _) = mean_sd(v);
        let se = ref_sd / (v.len() as f64).sqrt();
        // Same seeds as the reference: the means should agree far inside 3 SE (to the
        // reference's one decimal when the port is exact).
        assert!(
            (m - ref_mean).abs() <= 3.0 * se,
            "{what}: mean {m:.2} vs {ref_mean} (3 SE = {:.2})",
            3.0 * se
        );
        assert!(
            (m - ref_mean).abs() <= 0.051,
            "{what}: mean {m:.3} vs {ref_mean} (reported to 0.1)"
        );
    }
}

/// Per-achievement unlock rates (%) of the crafter repository's random-policy scores
/// (29 784 episodes; spec §3.2).
const REF_RATES: [f64; 22] = [
    0.00, 0.00, 9.32, 0.00, 50.18, 0.01, 24.38, 0.02, 0.14, 0.38, 0.01, 0.00, 0.00, 0.00, 0.00,
    0.32, 0.32, 0.00, 44.61, 0.01, 4.36, 93.60,
];

fn score(rates: &[f64]) -> f64 {
    (rates.iter().map(|r| (1.0 + r).ln()).sum::<f64>() / rates.len() as f64).exp() - 1.0
}

#[test]
fn random_policy_statistics_over_500_episodes() {
    let Some(tex) = textures() else { return };
    let mut lengths = Vec::new();
    let mut unlocked: Vec<[bool; 22]> = Vec::new();
    let mut deaths = 0;
    for seed in [1u64, 2] {
        let mut env = Crafter::new(
            CrafterConfig {
                seed,
                ..CrafterConfig::default()
            },
            tex.clone(),
        );
        let mut policy = Mt19937::new(seed as u32 + 100);
        for _ in 0..250 {
            env.reset(None);
            let mut len = 0;
            loop {
                let t = env.step(policy.randint(17) as usize);
                len += 1;
                if t.done {
                    deaths += (t.info.discount == 0.0) as usize;
                    let mut u = [false; 22];
                    for (i, &c) in t.info.achievements.iter().enumerate() {
                        u[i] = c > 0;
                    }
                    unlocked.push(u);
                    break;
                }
            }
            lengths.push(len as f64);
        }
    }
    let n = lengths.len() as f64;
    let (mean_len, _) = mean_sd(&lengths);
    // Reference: 167.9 (sd 44.8) over 29 784 episodes; this machine's 500: 166.1.
    let se = 44.8 / n.sqrt();
    assert!(
        (mean_len - 167.9).abs() <= 3.0 * se,
        "mean episode length {mean_len:.1} vs 167.9 ± {:.1}",
        3.0 * se
    );
    assert_eq!(
        deaths,
        lengths.len(),
        "every random-policy episode ends in death"
    );
    let mut rates = [0.0f64; 22];
    for (i, r) in rates.iter_mut().enumerate() {
        *r = 100.0 * unlocked.iter().filter(|u| u[i]).count() as f64 / n;
        let p = REF_RATES[i] / 100.0;
        let se = 100.0 * (p.max(1.0 / n) * (1.0 - p) / n).sqrt();
        assert!(
            (*r - REF_RATES[i]).abs() <= 3.0 * se,
            "{}: {r:.2} % vs {} % (3 SE = {:.2})",
            ACHIEVEMENT_NAMES[i],
            REF_RATES[i],
            3.0 * se
        );
    }
    // The score's standard error by bootstrap over episodes.
    let s = score(&rates);
    let mut boot = Mt19937::new(12345);
    let mut scores = Vec::new();
    for _ in 0..200 {
        let mut counts = [0usize; 22];
        for _ in 0..unlocked.len() {
            let u = &unlocked[boot.randint(unlocked.len() as u64) as usize];
            for i in 0..22 {
                counts[i] += u[i] as usize;
            }
        }
        let r: Vec<f64> = counts.iter().map(|&c| 100.0 * c as f64 / n).collect();
        scores.push(score(&r));
    }
    let (_, se) = mean_sd(&scores);
    assert!(
        (s - 1.55).abs() <= 3.0 * se,
        "Crafter score {s:.3} % vs 1.55 % (3 SE = {:.3})",
        3.0 * se
    );
    eprintln!(
        "random policy: {n} episodes, mean length {mean_len:.1}, score {s:.3} % (SE {se:.3})"
    );
}
