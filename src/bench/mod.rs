//! The measured units of `emerald-wgpu bench` and of the criterion benches (`benches/`), written
//! once: each builds its inputs and returns a [`Unit`] whose `run` does one iteration and
//! waits for the device.

use crate::agent::{Agent, Starts, imagine_with};
use crate::engine::ops;
use crate::error::{Error, Result};
use crate::model::{Batch, Memory, WmConfig, WorldModel};
use crate::nn::BlockKv;
use crate::trainer::TrainConfig;
use crate::{Gpu, engine::optim::AdamConfig};
use std::time::Instant;

pub mod blas;

/// How a unit's iteration time becomes its figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Per {
    /// `work / seconds × scale`, e.g. GFLOP/s (scale 1e-9) or frames/s (1).
    Rate { scale: f64, unit: &'static str },
    /// `seconds / work × scale`, e.g. µs per dispatch (scale 1e6) or s per update (1).
    Time { scale: f64, unit: &'static str },
}

/// One measured unit: `run` is one iteration, waiting for the device at its end.
pub struct Unit {
    pub bench: &'static str,
    pub case: String,
    /// Work per iteration (flops, dispatches, frames, updates, steps).
    pub work: f64,
    pub per: Per,
    run: Box<dyn FnMut() -> Result<()>>,
}

impl Unit {
    pub fn new(
        bench: &'static str,
        case: impl Into<String>,
        work: f64,
        per: Per,
        run: impl FnMut() -> Result<()> + 'static,
    ) -> Unit {
        Unit {
            bench,
            case: case.into(),
            work,
            per,
            run: Box::new(run),
        }
    }
    pub fn run(&mut self) -> Result<()> {
        (self.run)()
    }
    /// The figure for an iteration of `seconds`.
    pub fn figure(&self, seconds: f64) -> f64 {
        match self.per {
            Per::Rate { scale, .. } => self.work / seconds * scale,
            Per::Time { scale, .. } => seconds / self.work * scale,
        }
    }
    pub fn unit(&self) -> &'static str {
        match self.per {
            Per::Rate { unit, .. } | Per::Time { unit, .. } => unit,
        }
    }
}

/// A measured figure: the median iteration's, with the spread of the others.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Figure {
    pub bench: String,
    pub case: String,
    pub value: f64,
    pub unit: String,
    /// The figure of the fastest and the slowest iteration.
    pub best: f64,
    pub worst: f64,
    pub iterations: usize,
    pub median_seconds: f64,
    /// The first of the two untimed iterations (pipeline compilation, buffer pool).
    pub warmup_seconds: f64,
    /// Compute dispatches one iteration records (counted over the first timed one, after
    /// the untimed first has made whatever is made once).
    pub dispatches: u64,
    /// For imagination: `dispatches` per imagined step (the rollout's H steps).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dispatches_per_step: Option<f64>,
    /// The same case by other means in the same run (numpy's BLAS, the previous kernel),
    /// with `value / baseline`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub baselines: Vec<Baseline>,
}

/// A same-run baseline of a figure.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Baseline {
    pub name: String,
    pub value: f64,
    /// How many times faster the figure is than this baseline (for a rate value / baseline,
    /// for a time baseline / value).
    pub ratio: f64,
}

/// Runs `u` twice untimed, then for about `budget_s` seconds (at least `min_iters`, at most
/// `max_iters` iterations) and reports the median. `say` gets a line before the timed part
/// when one iteration is slow enough to be worth announcing.
pub fn measure(
    g: &Gpu,
    u: &mut Unit,
    budget_s: f64,
    min_iters: usize,
    max_iters: usize,
    mut say: impl FnMut(&str),
) -> Result<Figure> {
    let t0 = Instant::now();
    u.run()?;
    let first = t0.elapsed().as_secs_f64();
    // A second untimed iteration: the first compiles pipelines and fills the buffer pool,
    // and the second still grows the pool where the first freed late (a world-model step:
    // 0.21 s, then 0.17 s from the third on); the count of timed ones is sized from it.
    let t1 = Instant::now();
    u.run()?;
    let warm = t1.elapsed().as_secs_f64();
    let iters = if warm > 0.0 {
        ((budget_s / warm) as usize).clamp(min_iters.max(1), max_iters.max(1))
    } else {
        max_iters.max(1)
    };
    if warm * iters as f64 > 5.0 {
        say(&format!(
            "{} / {}: a warm iteration takes {warm:.1} s; {iters} timed ≈ {:.0} s",
            u.bench,
            u.case,
            warm * iters as f64
        ));
    }
    let mut times = Vec::with_capacity(iters);
    let mut dispatches = 0;
    for i in 0..iters {
        let (t, d0) = (Instant::now(), g.exec_stats().dispatches);
        u.run()?;
        times.push(t.elapsed().as_secs_f64());
        if i == 0 {
            // After the untimed first: anything made once (tables, caches) is made by then.
            dispatches = g.exec_stats().dispatches - d0;
        }
    }
    times.sort_by(f64::total_cmp);
    let med = times[times.len() / 2];
    let (lo, hi) = (times[0], times[times.len() - 1]);
    let (best, worst) = (u.figure(lo), u.figure(hi));
    Ok(Figure {
        bench: u.bench.to_string(),
        case: u.case.clone(),
        value: u.figure(med),
        unit: u.unit().to_string(),
        best,
        worst,
        iterations: times.len(),
        median_seconds: med,
        warmup_seconds: first,
        dispatches,
        dispatches_per_step: None,
        baselines: Vec::new(),
    })
}

/// The kernels before issue 14 on CPU adapters: every matmul on `fast`. The benches measure
/// it beside the device's choice, in the same run, while it stays selectable.
pub const OLD_PATH: &str = "matmul=fast";

/// Runs `f` with [`OLD_PATH`] forced and puts the device's choices back after; `None` (and
/// `f` not run) when every matmul class is on `fast` already or `fast` cannot run here.
pub fn with_old_path<T>(g: &Gpu, f: impl FnOnce() -> Result<T>) -> Result<Option<T>> {
    let now = g.kernel_choices()?;
    let differs = now
        .split(',')
        .any(|c| c.starts_with("matmul.") && !c.ends_with("=fast"));
    if !differs || g.variant_unsupported("matmul", "fast").is_some() {
        return Ok(None);
    }
    g.force_kernels(OLD_PATH)?;
    let r = f();
    g.force_kernels(&now)?;
    r.map(Some)
}

/// Deterministic inputs in [−0.5, 0.5) (the values do not matter for speed).
pub fn data(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
        .collect()
}

/// C = A·op(B) of (M, K)·(K, N) (or (N, K)ᵀ when `tb`): GFLOP/s.
pub fn matmul(g: &Gpu, m: usize, k: usize, n: usize, tb: bool) -> Result<Unit> {
    matmul_variant(g, &MatmulShape::plain(m, k, n, tb), None)
}

/// One matmul of the benchmark: `batch` products (M, K)·(K, N) (B transposed when `tb`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatmulShape {
    /// What the shape is in the model (empty for a plain square).
    pub label: &'static str,
    pub batch: usize,
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub tb: bool,
}

impl MatmulShape {
    pub const fn plain(m: usize, k: usize, n: usize, tb: bool) -> MatmulShape {
        MatmulShape {
            label: "",
            batch: 1,
            m,
            k,
            n,
            tb,
        }
    }
    pub fn flops(&self) -> f64 {
        2.0 * (self.batch * self.m * self.k * self.n) as f64
    }
    /// `1024x1024 * (1024x1024)^T`, with the batch and label when there are.
    pub fn case(&self) -> String {
        let b = if self.tb {
            format!("({}x{})^T", self.n, self.k)
        } else {
            format!("{}x{}", self.k, self.n)
        };
        let batch = if self.batch > 1 {
            format!("{} × ", self.batch)
        } else {
            String::new()
        };
        let label = if self.label.is_empty() {
            String::new()
        } else {
            format!(" [{}]", self.label)
        };
        format!("{batch}{}x{} * {b}{label}", self.m, self.k)
    }
}

/// The matmul benchmark's shapes: a square, and the model's (the issue-14 targets): the
/// MaskGIT linears, the thin im2col GEMM of the first 3-channel convolution over 64 frames,
/// the per-head attention products of 16 tokens, a backward-shaped product with B
/// transposed, and K above one dispatch's loop limit (split and summed).
pub const MATMUL_SHAPES: &[MatmulShape] = &[
    MatmulShape::plain(1024, 1024, 1024, false),
    MatmulShape {
        label: "MaskGIT linear",
        ..MatmulShape::plain(4096, 256, 768, false)
    },
    MatmulShape {
        label: "im2col, first conv, 64 frames",
        ..MatmulShape::plain(65536, 48, 32, false)
    },
    MatmulShape {
        label: "per-head scores, 16 tokens, 16×8 heads",
        batch: 128,
        ..MatmulShape::plain(16, 64, 16, true)
    },
    MatmulShape {
        label: "backward-shaped",
        ..MatmulShape::plain(1024, 512, 512, true)
    },
    MatmulShape {
        label: "K above the loop limit",
        ..MatmulShape::plain(64, 9000, 64, false)
    },
    MatmulShape::plain(16384, 1024, 128, false),
];

/// One product of `shape` with the `matmul` variant `variant` (`None`: the device's choice).
pub fn matmul_variant(g: &Gpu, shape: &MatmulShape, variant: Option<&'static str>) -> Result<Unit> {
    let s = *shape;
    let lead = |r: usize, c: usize| {
        if s.batch > 1 {
            vec![s.batch, r, c]
        } else {
            vec![r, c]
        }
    };
    let sa = lead(s.m, s.k);
    let sb = if s.tb { lead(s.n, s.k) } else { lead(s.k, s.n) };
    let a = g.upload("a", &sa, &data(sa.iter().product()))?;
    let b = g.upload("b", &sb, &data(sb.iter().product()))?;
    let g = g.clone();
    let case = match variant {
        Some(v) => format!("{} ({v})", s.case()),
        None => s.case(),
    };
    Ok(Unit::new(
        "matmul",
        case,
        s.flops(),
        Per::Rate {
            scale: 1e-9,
            unit: "GFLOP/s",
        },
        move || {
            g.no_grad(|| ops::matmul::mm_variant(&a, &b, false, s.tb, variant))?;
            g.finish()
        },
    ))
}

/// A chain of `n` small dependent elementwise ops recorded in one phase: µs per dispatch
/// (recording, submit and execution; the floor under every small op).
pub fn dispatch_chain(g: &Gpu, n: usize) -> Result<Unit> {
    let x = g.upload("x", &[256], &data(256))?;
    let g = g.clone();
    Ok(Unit::new(
        "dispatch",
        format!("chain of {n} dependent elementwise ops"),
        n as f64,
        Per::Time {
            scale: 1e6,
            unit: "µs/dispatch",
        },
        move || {
            let mut h = x.clone();
            for i in 0..n {
                h = if i % 2 == 0 {
                    h.tanh()?
                } else {
                    h.affine(1.5, 0.1)?
                };
            }
            g.finish()
        },
    ))
}

/// A convolution over `frames` frames of H×H×Cin (k4 s2 p1, or k3 s1 p1 for k = 3; a
/// transposed one when `transposed`): GFLOP/s of its multiply-adds.
pub fn conv(
    g: &Gpu,
    frames: usize,
    h: usize,
    cin: usize,
    cout: usize,
    k: usize,
    transposed: bool,
) -> Result<Unit> {
    let x = g.upload("x", &[frames, h, h, cin], &data(frames * h * h * cin))?;
    let w = g.upload("w", &[k, k, cin, cout], &data(k * k * cin * cout))?;
    let (stride, pad) = if k == 3 { (1, 1) } else { (2, 1) };
    let ho = if transposed {
        (h - 1) * stride + k - 2 * pad
    } else {
        (h + 2 * pad - k) / stride + 1
    };
    // Every output of the transposed conv gathers K²/s² inputs on average.
    let macs = if transposed {
        frames * h * h * cin * cout * k * k
    } else {
        frames * ho * ho * cout * k * k * cin
    };
    let g = g.clone();
    Ok(Unit::new(
        "conv",
        format!(
            "{} {h}x{h}x{cin} -> {ho}x{ho}x{cout} (k{k} s{stride}), {frames} frames",
            if transposed { "convT" } else { "conv" }
        ),
        (2 * macs) as f64,
        Per::Rate {
            scale: 1e-9,
            unit: "GFLOP/s",
        },
        move || {
            if transposed {
                ops::conv_transpose2d(&x, &w, None, k, stride, pad)?;
            } else {
                ops::conv2d(&x, &w, None, ops::ConvSpec::new(k, stride, pad))?;
            }
            g.finish()
        },
    ))
}

/// One imagination query step of attention for `starts` caches of `context` + 1 keys of the
/// model's width (split in halves when one binding cannot hold the keys): queries/s.
pub fn attention(g: &Gpu, cfg: &WmConfig, starts: usize) -> Result<Unit> {
    let (s, hd) = (cfg.context + 1, cfg.width);
    let mut parts = 1;
    while starts.div_ceil(parts) * s * hd * 4 > g.max_tensor_bytes().0 as usize {
        parts *= 2;
    }
    let m = starts.div_ceil(parts);
    let q = g.upload("q", &[m, 1, hd], &data(m * hd))?;
    let ks = (0..parts)
        .map(|_| g.upload("k", &[m, s, hd], &data(m * s * hd)))
        .collect::<Result<Vec<_>>>()?;
    let pos = g.upload("pos", &[s, hd], &data(s * hd))?;
    let u = g.upload("u", &[hd], &data(hd))?;
    let flags = g.zeros(&[m, s])?;
    let att = ops::RelAttention {
        heads: cfg.heads,
        context: cfg.context,
        shifted: true,
        dropout: 0.0,
        seed: 0,
        stream: 0,
    };
    let g = g.clone();
    Ok(Unit::new(
        "attention",
        format!(
            "imagination step, {starts} caches of {s} keys, {} heads of {}",
            cfg.heads,
            hd / cfg.heads
        ),
        (m * parts) as f64,
        Per::Rate {
            scale: 1.0,
            unit: "queries/s",
        },
        move || {
            for k in &ks {
                ops::rel_pos_attention(&q, k, k, &pos, &u, &u, &flags, &att)?;
            }
            g.finish()
        },
    ))
}

/// Synthetic imagination starts (random one-hot latents, states and full caches): the cost
/// does not depend on the values, and real ones would need an observe pass over as many
/// frames.
pub fn synthetic_starts(g: &Gpu, cfg: &WmConfig, n: usize) -> Result<Starts> {
    let g2 = cfg.grid * cfg.grid;
    let logits = ops::uniform(g, &[n, g2, cfg.groups, cfg.classes], 1, 1)?;
    let z = ops::categorical_sample(&logits, 0.01, 1, 2)?;
    let h = ops::uniform(g, &[n, cfg.width], 1, 3)?;
    let blocks = (0..cfg.blocks)
        .map(|i| {
            Ok(BlockKv {
                k: ops::uniform(g, &[n, cfg.context, cfg.width], 1, 10 + 2 * i as u64)?,
                v: ops::uniform(g, &[n, cfg.context, cfg.width], 1, 11 + 2 * i as u64)?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Starts {
        z,
        h,
        cont0: g.full(&[n], 1.0)?,
        memory: Memory {
            blocks,
            flags: g.zeros(&[n, cfg.context])?,
            last_z: None,
        },
    })
}

/// One imagined rollout of the preset's horizon from `starts` synthetic starts with
/// `mask_steps` MaskGIT passes (`heads`: also the reward/continue/critic heads, λ-returns
/// and the return normalisation, as the actor-critic update runs them): imagined frames/s.
pub fn imagination(
    g: &Gpu,
    preset: &TrainConfig,
    starts: usize,
    mask_steps: usize,
    heads: bool,
) -> Result<Unit> {
    let mut ac = preset.agent;
    ac.mask_steps = mask_steps;
    let agent = Agent::new(g, preset.wm.clone(), ac, 0)?;
    let st = synthetic_starts(g, &preset.wm, starts)?;
    let g = g.clone();
    let mut step = 0;
    Ok(Unit::new(
        "imagination",
        format!(
            "{} {starts} starts, H {}, S {mask_steps}{}",
            preset.preset,
            ac.horizon,
            if heads { ", heads + returns" } else { "" }
        ),
        (starts * ac.horizon) as f64,
        Per::Rate {
            scale: 1.0,
            unit: "imagined frames/s",
        },
        move || {
            step += 1;
            if heads {
                agent.imagined_losses(&st, 0, step)?.actor.item()?;
            } else {
                g.no_grad(|| {
                    imagine_with(
                        &agent.wm,
                        &agent.ac,
                        &st,
                        &agent.cfg,
                        0,
                        step,
                        0,
                        |_| Ok(()),
                    )
                })?;
                g.finish()?;
            }
            Ok(())
        },
    ))
}

/// A (B, T) batch of synthetic frames for the world model of `cfg`.
pub fn synthetic_batch(g: &Gpu, cfg: &WmConfig, b: usize, t: usize) -> Result<Batch> {
    let side = cfg.image;
    let n = b * t;
    let obs: Vec<f32> = (0..n * side * side * 3)
        .map(|i| ((i * 7919 % 255) as f32) / 255.0 - 0.5)
        .collect();
    let a: Vec<f32> = (0..n).map(|i| (i * 7 % cfg.actions) as f32).collect();
    let first: Vec<f32> = (0..n).map(|i| if i % t == 0 { 1.0 } else { 0.0 }).collect();
    Ok(Batch {
        obs: g.upload("obs", &[b, t, side, side, 3], &obs)?,
        actions: ops::one_hot(&g.upload("a", &[b, t], &a)?, cfg.actions)?,
        rewards: g.zeros(&[b, t])?,
        continues: g.full(&[b, t], 1.0)?,
        is_first: g.upload("f", &[b, t], &first)?,
    })
}

/// One world-model training step (forward over the preset's (B, T), backward, Adam):
/// seconds per update.
pub fn wm_step(g: &Gpu, preset: &TrainConfig) -> Result<Unit> {
    let (b, t) = (preset.batch, preset.seq);
    let mut wm = WorldModel::new(g, preset.wm.clone(), 0)?;
    let batch = synthetic_batch(g, &preset.wm, b, t)?;
    let adam = AdamConfig {
        lr: 1e-4,
        eps: 1e-8,
        clip: Some(1000.0),
        ..AdamConfig::default()
    };
    let mut step = 0;
    Ok(Unit::new(
        "wm-step",
        format!("{} world-model update, B {b} × T {t}", preset.preset),
        1.0,
        Per::Time {
            scale: 1.0,
            unit: "s/update",
        },
        move || {
            step += 1;
            let (losses, _) = wm.train_step(&batch, None, &adam, 0, step)?;
            if !losses.total.is_finite() {
                return Err(Error::Invalid(format!(
                    "wm-step: non-finite loss {} on synthetic data",
                    losses.total
                )));
            }
            Ok(())
        },
    ))
}

/// One whole agent update (world model, imagination from its posterior, actor and critic,
/// slow critic) at the preset's (B, T): seconds per update.
pub fn agent_step(g: &Gpu, preset: &TrainConfig) -> Result<Unit> {
    let (b, t) = (preset.batch, preset.seq);
    let mut agent = Agent::new(g, preset.wm.clone(), preset.agent, 0)?;
    let batch = synthetic_batch(g, &preset.wm, b, t)?;
    let mut step = 0;
    Ok(Unit::new(
        "agent-step",
        format!(
            "{} agent update, B {b} × T {t}, H {}, S {}",
            preset.preset, preset.agent.horizon, preset.agent.mask_steps
        ),
        1.0,
        Per::Time {
            scale: 1.0,
            unit: "s/update",
        },
        move || {
            step += 1;
            agent.train_step(&batch, None, 0, step)?;
            Ok(())
        },
    ))
}

/// The native Crafter with uniform random actions, `envs` environments on `threads`
/// threads, `steps` steps per iteration: env steps/s (rendering included).
pub fn crafter(
    assets: Option<&std::path::Path>,
    envs: usize,
    threads: usize,
    steps: usize,
) -> Result<Unit> {
    use crate::envs::VecEnv;
    use crate::envs::crafter::{assets::Textures, rng::Mt19937};
    let tex = std::sync::Arc::new(Textures::find(assets).map_err(Error::Invalid)?);
    let list = crate::envs::make::native_crafters(&tex, 0, envs, Some(10_000));
    let mut vec = VecEnv::new(list, threads)?;
    vec.reset()?;
    let mut policy = Mt19937::new(0);
    let rounds = steps.div_ceil(envs);
    Ok(Unit::new(
        "crafter",
        format!("native Crafter, {envs} envs on {threads} threads"),
        (rounds * envs) as f64,
        Per::Rate {
            scale: 1.0,
            unit: "env steps/s",
        },
        move || {
            for _ in 0..rounds {
                let actions: Vec<usize> = (0..envs).map(|_| policy.randint(17) as usize).collect();
                vec.step(&actions)?;
            }
            Ok(())
        },
    ))
}
