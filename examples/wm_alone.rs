//! The world model alone on a learning task's random-policy data: how fast its reward head
//! learns a reward, and whether h keeps what that reward needs. The experiments behind
//! BENCHMARKS.md's "learning tasks (second session)" figures.
//!
//! ```sh
//! cargo run --release --example wm_alone -- identity 100 [key=value …]
//! ```
//!
//! Keys are `train --set`'s (`agent.wm_lr=4e-3`, `head_init=prefill`, `wm.rec_scale=0.01`,
//! …). Environment switches: `REWARD=action` replaces the task's reward by
//! [a_{t−1} = 0], `REWARD=previous` by [the symbol of frame t−1 = 0] (identity: the frame's
//! background colour), so each input of identity's reward [a_{t−1} = symbol_{t−1}] can be
//! learned alone; `LOSSES=w_rec,w_rew,w_con,w_dyn,w_rep,w_mask` trains on that weighting of
//! the six loss terms instead of the model's own. Every 10 updates it prints the losses and
//! the separation in h of the steps with reward 1 from the rest, against h's spread.

use emerald_wgpu::engine::Gpu;
use emerald_wgpu::envs::tasks::Task;
use emerald_wgpu::model::{Batch, Losses, WorldModel};
use emerald_wgpu::trainer::TrainConfig;

const FRAME: usize = 64 * 64 * 3;

/// Steps in the replay's convention: the frame, the action that led to it, the reward and
/// continue received with it, whether an episode starts there.
#[derive(Default)]
struct Data {
    obs: Vec<u8>,
    act: Vec<u8>,
    rew: Vec<f32>,
    con: Vec<f32>,
    first: Vec<f32>,
}

/// A small LCG: the probe's own draws, independent of the project's streams.
struct Lcg(u64);
impl Lcg {
    fn below(&mut self, n: usize) -> usize {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 33) % n as u64) as usize
    }
}

fn collect(task: Task, steps: usize, seed: u64) -> Data {
    let mut env = task.make(seed);
    let mut rng = Lcg(seed ^ 0x5151);
    let mut d = Data::default();
    let mut obs = env.reset(None).to_vec();
    let (mut prev_a, mut prev_r, mut first) = (0u8, 0f32, true);
    while d.act.len() < steps {
        d.obs.extend_from_slice(&obs);
        d.act.push(prev_a);
        d.rew.push(prev_r);
        d.con.push(1.0);
        d.first.push(first as u8 as f32);
        let a = rng.below(task.num_actions());
        let t = env.step(a);
        if t.done {
            d.obs.extend_from_slice(t.obs);
            d.act.push(a as u8);
            d.rew.push(t.reward as f32);
            d.con.push((t.info.discount > 0.0) as u8 as f32);
            d.first.push(0.0);
            obs = env.reset(None).to_vec();
            (prev_a, prev_r, first) = (0, 0.0, true);
        } else {
            obs = t.obs.to_vec();
            (prev_a, prev_r, first) = (a as u8, t.reward as f32, false);
        }
    }
    d
}

fn batch(g: &Gpu, d: &Data, starts: &[usize], t: usize, actions: usize) -> Batch {
    let b = starts.len();
    let (mut o, mut a, mut r, mut c, mut f) = (vec![], vec![], vec![], vec![], vec![]);
    for &s in starts {
        for k in 0..t {
            let i = s + k;
            o.extend(
                d.obs[i * FRAME..(i + 1) * FRAME]
                    .iter()
                    .map(|&x| x as f32 / 255.0 - 0.5),
            );
            a.extend((0..actions).map(|j| (j == d.act[i] as usize) as u8 as f32));
            r.push(d.rew[i]);
            c.push(d.con[i]);
            f.push(if k == 0 { 1.0 } else { d.first[i] });
        }
    }
    let up = |name: &str, shape: &[usize], v: &[f32]| g.upload(name, shape, v).expect("upload");
    Batch {
        obs: up("obs", &[b, t, 64, 64, 3], &o),
        actions: up("actions", &[b, t, actions], &a),
        rewards: up("rewards", &[b, t], &r),
        continues: up("continues", &[b, t], &c),
        is_first: up("is_first", &[b, t], &f),
    }
}

/// |mean h(reward 1) − mean h(others)| and the spread of h (root of the summed variances),
/// over the batch's steps after the first.
fn separation(h: &[f32], w: usize, d: &Data, starts: &[usize], t: usize) -> (f64, f64) {
    let (mut m1, mut m0, mut n1, mut n0) = (vec![0f64; w], vec![0f64; w], 0f64, 0f64);
    let mut rows = Vec::new();
    for (bi, &s) in starts.iter().enumerate() {
        for k in 1..t {
            if d.first[s + k] != 0.0 {
                continue;
            }
            let row = &h[(bi * t + k) * w..(bi * t + k + 1) * w];
            let (m, n) = if d.rew[s + k] > 0.5 {
                (&mut m1, &mut n1)
            } else {
                (&mut m0, &mut n0)
            };
            *n += 1.0;
            for j in 0..w {
                m[j] += row[j] as f64;
            }
            rows.push(row);
        }
    }
    let gap = (0..w)
        .map(|j| (m1[j] / n1.max(1.0) - m0[j] / n0.max(1.0)).powi(2))
        .sum::<f64>()
        .sqrt();
    let n = rows.len().max(1) as f64;
    let mean: Vec<f64> = (0..w)
        .map(|j| rows.iter().map(|r| r[j] as f64).sum::<f64>() / n)
        .collect();
    let var: f64 = rows
        .iter()
        .map(|r| (0..w).map(|j| (r[j] as f64 - mean[j]).powi(2)).sum::<f64>())
        .sum::<f64>()
        / n;
    (gap, var.sqrt())
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let task = Task::parse(args.first().map_or("identity", |s| s.as_str()))
        .expect("a task: identity, catch or memory");
    let updates: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(100);
    let mut cfg = TrainConfig::preset("learn").expect("the learn preset");
    cfg.wm.actions = task.num_actions();
    for kv in args.iter().skip(2) {
        let (k, v) = kv.split_once('=').expect("key=value");
        cfg.set(k, v).expect("a configuration key");
    }
    let g = Gpu::from_arg(None).expect("a GPU adapter");
    let mut wm = WorldModel::new(&g, cfg.wm.clone(), cfg.seed).expect("world model");
    let mut d = collect(task, 20_000, 7);
    match std::env::var("REWARD").as_deref() {
        Ok("action") => {
            for i in 0..d.act.len() {
                d.rew[i] = (d.first[i] == 0.0 && d.act[i] == 0) as u8 as f32;
            }
        }
        Ok("previous") => {
            // Identity's background colour names the symbol on show.
            let mut colours: Vec<&[u8]> = Vec::new();
            let symbol: Vec<usize> = (0..d.act.len())
                .map(|i| {
                    let c = &d.obs[i * FRAME..i * FRAME + 3];
                    colours.iter().position(|&x| x == c).unwrap_or_else(|| {
                        colours.push(c);
                        colours.len() - 1
                    })
                })
                .collect();
            for i in (1..d.act.len()).rev() {
                d.rew[i] = (d.first[i] == 0.0 && symbol[i - 1] == 0) as u8 as f32;
            }
        }
        _ => {}
    }
    if cfg.head_init == "prefill" {
        wm.init_head_biases(&d.rew, &d.con).expect("head init");
    }
    let weights: Option<Vec<f32>> = std::env::var("LOSSES").ok().map(|w| {
        w.split(',')
            .map(|x| x.parse().expect("six numbers"))
            .collect::<Vec<f32>>()
    });
    assert!(
        weights.as_ref().is_none_or(|w| w.len() == 6),
        "LOSSES takes six weights: rec, rew, con, dyn, rep, mask"
    );
    let (b, t) = (cfg.batch, cfg.seq);
    let mut rng = Lcg(99);
    let t0 = std::time::Instant::now();
    for u in 0..updates {
        let starts: Vec<usize> = (0..b).map(|_| rng.below(d.act.len() - t)).collect();
        let bt = batch(&g, &d, &starts, t, cfg.wm.actions);
        if u % 10 == 0 {
            let f = g
                .no_grad(|| wm.losses_full(&bt, None, cfg.seed, u as u64))
                .expect("forward");
            let h = f.posterior.h.to_vec().expect("read h");
            let (gap, spread) = separation(&h, cfg.wm.width, &d, &starts, t);
            println!(
                "update {u}: h of reward-1 steps {gap:.3} from the rest, h's spread {spread:.3}"
            );
        }
        let l: Losses = match &weights {
            None => {
                wm.train_step_full(&bt, None, &cfg.agent.wm_adam, cfg.seed, u as u64)
                    .expect("step")
                    .0
            }
            Some(w) => {
                let tape = g.tape().expect("tape");
                let f = wm
                    .losses_full(&bt, None, cfg.seed, u as u64)
                    .expect("forward");
                let mut total = f.parts[0].mul_scalar(w[0]).expect("scale");
                for (part, &wk) in f.parts.iter().zip(w).skip(1) {
                    total = total
                        .add(&part.mul_scalar(wk).expect("scale"))
                        .expect("add");
                }
                tape.backward(&total).expect("backward");
                wm.params.group.adam_step(&cfg.agent.wm_adam).expect("adam");
                let v: Vec<f32> = f.parts.iter().map(|p| p.item().expect("read")).collect();
                Losses {
                    total: 0.0,
                    rec: v[0],
                    rew: v[1],
                    con: v[2],
                    dyn_: v[3],
                    rep: v[4],
                    mask: v[5],
                    rew_err: f.reward_error.item().expect("read"),
                }
            }
        };
        if u % 10 == 9 {
            println!(
                "update {}: rec {:.1} reward {:.3} (error {:.3}) continue {:.3} dyn {:.2} mask {:.2}, {:.0} s",
                u + 1,
                l.rec,
                l.rew,
                l.rew_err,
                l.con,
                l.dyn_,
                l.mask,
                t0.elapsed().as_secs_f32()
            );
        }
    }
}
