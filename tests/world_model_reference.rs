//! The tiny world model's loss computed on the GPU equals the same model run through the CPU
//! reference ops in f64 (an independent re-statement of `model/*.rs` with `src/cpu/`). The
//! random draws (latent sample, MaskGIT mask) are the same counter-based streams on both.
//! Tolerances: f32 vs f64 through ~40 layers of a tiny model: 1e-3 relative on each loss
//! term; gradients (f32 backward vs f64 central differences with h = 1e-4, whose own error
//! is ~1e-8/h² relative): 1e-5 absolute + 5e-3 relative (the worst seen here is 8.9e-4
//! relative).

mod model_ref;

use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops::{self, BinaryOp};
use emerald_wgpu::engine::rng;
use emerald_wgpu::model::{Batch, WmConfig, WorldModel};
use model_ref::*;

/// Values at the base point that the GPU treats as constants (stop-gradients, the sampled
/// one-hot): with them fixed, finite differences of the reference give the GPU's gradients
/// (straight-through `onehot + p − sg(p)` included).
#[derive(Clone)]
struct Base {
    post: CpuTensor,
    prior: CpuTensor,
    z: CpuTensor,
    p: CpuTensor,
    init: CpuTensor,
}

/// The six losses of `WorldModel::losses` for a batch without memory, in f64, and the base
/// values (when `base` is None, this call is the base point).
#[allow(clippy::too_many_arguments)]
fn reference(
    p: &P,
    cfg: &WmConfig,
    obs: &CpuTensor,
    actions: &CpuTensor,
    rewards: &CpuTensor,
    conts: &CpuTensor,
    first: &CpuTensor,
    seed: u64,
    step: u64,
    free: f64,
    base: Option<&Base>,
) -> ([f64; 6], Base) {
    let (b, t) = (obs.shape[0], obs.shape[1]);
    let n = b * t;
    let (g2, gg, k) = (cfg.grid * cfg.grid, cfg.groups, cfg.classes);
    let stream = |tag: u32| rng::stream_id(step, tag);
    let x = reshape(obs, &[n, cfg.image, cfg.image, 3]);
    // Encoder.
    let mut h = x.clone();
    for (i, _) in cfg.channels.iter().enumerate() {
        h = conv(p, &format!("encoder.stage{i}.conv"), &h, 4, 2, 1);
        for r in 0..cfg.res_blocks {
            h = res(p, &format!("encoder.stage{i}.res{r}"), &h);
        }
    }
    let post = reshape(&conv(p, "encoder.logits", &h, 3, 1, 1), &[n, g2, gg, k]);
    let z_hot = match base {
        Some(b0) => b0.z.clone(),
        None => cpu::categorical_sample(&post, 0.01, seed, stream(1)),
    };
    let p_now = unimix(&post);
    let p0 = base.map_or(p_now.clone(), |b0| b0.p.clone());
    // Straight-through: the value is the one-hot, the derivative that of the probabilities.
    let z = CpuTensor::new(
        &post.shape,
        z_hot
            .data
            .iter()
            .zip(&p_now.data)
            .zip(&p0.data)
            .map(|((h, a), b)| h + a - b)
            .collect(),
    );
    // Initial latent: mode of the dynamics head at w.
    let latent = |hh: &CpuTensor| latent(p, cfg, hh);
    let w = reshape(&p["tssm.initial"], &[1, cfg.width]);
    let init_logits = reshape(
        &linear(p, "tssm.maskgit.dynamics", &latent(&w)),
        &[1, g2, gg, k],
    );
    // Detached on the GPU (an argmax): fixed at the base point.
    let init = base.map_or_else(
        || cpu::one_hot(&cpu::argmax(&init_logits), k),
        |b0| b0.init.clone(),
    );
    let per = g2 * gg * k;
    let mut prev = CpuTensor::zeros(&[n, g2, gg, k]);
    for bi in 0..b {
        for ti in 0..t {
            let r = bi * t + ti;
            let src = if ti == 0 || first.data[r] != 0.0 {
                &init.data[..]
            } else {
                &z.data[(r - 1) * per..r * per]
            };
            prev.data[r * per..(r + 1) * per].copy_from_slice(src);
        }
    }
    let keep = CpuTensor::new(&[b, t, 1], first.data.iter().map(|f| 1.0 - f).collect());
    let a = cpu::binary(actions, &keep, BinaryOp::Mul);
    let e = reshape(&proj(p, "tssm.proj", cfg, &prev), &[b, t, cfg.width]);
    let x2 = mixer(p, &e, &a);
    // Temporal transformer (no memory, dropout off in the tiny preset).
    let (x2, _) = transformer(p, cfg, &x2, None, first, false);
    let h = reshape(&x2, &[n, cfg.width]);
    // Decoder.
    let hh = silu(&ln(
        p,
        "decoder.h.norm",
        &linear(p, "decoder.h.linear", &h),
        1e-3,
    ));
    let hh = conv(
        p,
        "decoder.h.conv",
        &reshape(&hh, &[n, cfg.grid, cfg.grid, cfg.proj_channels]),
        1,
        1,
        0,
    );
    let zz = reshape(&z, &[n, cfg.grid, cfg.grid, gg * k]);
    let mut y = conv(p, "decoder.mix", &cpu::concat(&[&zz, &hh], 3), 1, 1, 0);
    for (i, _) in cfg.channels.iter().enumerate() {
        for r in 0..cfg.res_blocks {
            y = res(p, &format!("decoder.stage{i}.res{r}"), &y);
        }
        let wname = format!("decoder.stage{i}.up");
        y = cpu::conv_transpose2d(
            &y,
            &p[&format!("{wname}.weight")],
            p.get(&format!("{wname}.bias")),
            4,
            2,
            1,
        );
    }
    let l_rec = y
        .data
        .iter()
        .zip(&x.data)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        / n as f64;
    let rew = head(p, "reward", cfg, &z, &h);
    let l_rew = cpu::symlog_twohot_loss(&rew, &reshape(rewards, &[n]))
        .data
        .iter()
        .sum::<f64>()
        / n as f64;
    let con = head(p, "continue", cfg, &z, &h);
    let l_con = con
        .data
        .iter()
        .zip(&conts.data)
        .map(|(l, c)| (1.0 + l.exp()).ln() - c * l)
        .sum::<f64>()
        / n as f64;
    let c = latent(&h);
    let prior = reshape(&linear(p, "tssm.maskgit.dynamics", &c), &[n, g2 * gg, k]);
    let post_t = reshape(&post, &[n, g2 * gg, k]);
    // L_dyn: the posterior under stop-gradient; L_rep: the prior under stop-gradient.
    let (post_c, prior_c) = match base {
        Some(b0) => (b0.post.clone(), b0.prior.clone()),
        None => (post_t.clone(), prior.clone()),
    };
    let l_dyn = kl_loss(&post_c, &prior, None, gg, free);
    let l_rep = kl_loss(&post_t, &prior_c, None, gg, free);
    let tokens = cfg.tokens();
    let counts: Vec<usize> = ops::maskgit_train_counts(n, tokens, seed, stream(2))
        .iter()
        .map(|&c| c as usize)
        .collect();
    let mask = cpu::maskgit_select(&cpu::uniform(&[n, tokens], seed, stream(2) + 1), &counts);
    let classes = cpu::argmax(&reshape(&z_hot, &[n, tokens, k]));
    let tok = CpuTensor::new(
        &[n, g2, gg],
        classes
            .data
            .iter()
            .zip(&mask.data)
            .map(|(c, m)| if *m != 0.0 { k as f64 } else { *c })
            .collect(),
    );
    let pred = reshape(&maskgit_predict(p, cfg, &tok, &c), &[n, tokens, k]);
    let l_mask = kl_loss(&post_c, &pred, Some(&mask), tokens, free);
    let b0 = Base {
        post: post_t,
        prior,
        z: z_hot,
        p: p_now,
        init,
    };
    ([l_rec, l_rew, l_con, l_dyn, l_rep, l_mask], b0)
}

#[test]
fn tiny_world_model_losses_equal_the_cpu_reference() {
    let Some(g) = gpu() else { return };
    let cfg = WmConfig::tiny();
    let wm = WorldModel::new(&g, cfg.clone(), 11).expect("wm");
    let (b, t) = (2, 4);
    let side = cfg.image;
    let ov: Vec<f32> = (0..b * t * side * side * 3)
        .map(|i| ((i * 7919 % 255) as f32) / 255.0 - 0.5)
        .collect();
    let av = [0., 1., 2., 1., 0., 2., 2., 0.];
    let rv = [0., 1., 0., 0., 0.1, 0., -1., 0.];
    let cv = [1., 1., 1., 0., 1., 1., 1., 1.];
    let fv = [1., 0., 0., 0., 1., 0., 1., 0.];
    let obs = g.upload("obs", &[b, t, side, side, 3], &ov).expect("obs");
    let actions =
        ops::one_hot(&g.upload("a", &[b, t], &av).expect("a"), cfg.actions).expect("actions");
    let batch = Batch {
        obs,
        actions: actions.clone(),
        rewards: g.upload("r", &[b, t], &rv).expect("r"),
        continues: g.upload("c", &[b, t], &cv).expect("c"),
        is_first: g.upload("f", &[b, t], &fv).expect("f"),
    };
    let (seed, step) = (3, 7);
    let params = read_params(&wm.params.group);
    let cpu_batch = (
        CpuTensor::from_f32(&[b, t, side, side, 3], &ov),
        CpuTensor::from_f32(&[b, t, cfg.actions], &actions.to_vec().expect("read")),
        CpuTensor::from_f32(&[b, t], &rv),
        CpuTensor::from_f32(&[b, t], &cv),
        CpuTensor::from_f32(&[b, t], &fv),
    );
    let run = |p: &P, free: f64, base: Option<&Base>| {
        reference(
            p,
            &cfg,
            &cpu_batch.0,
            &cpu_batch.1,
            &cpu_batch.2,
            &cpu_batch.3,
            &cpu_batch.4,
            seed,
            step,
            free,
            base,
        )
    };
    let names = ["rec", "rew", "con", "dyn", "rep", "mask"];
    let mut wm = wm;
    for free in [1.0f32, 0.0] {
        // Free nats 0 makes the KL terms unclipped, so their values are compared too.
        wm.loss.free_nats = free;
        let (_, parts, _) = g
            .no_grad(|| wm.losses(&batch, None, seed, step))
            .expect("losses");
        let got: Vec<f32> = parts.iter().map(|t| t.item().expect("item")).collect();
        let (want, _) = run(&params, free as f64, None);
        eprintln!("free {free}: GPU {got:?}\nCPU {want:?}");
        for i in 0..6 {
            let (gv, wv) = (got[i] as f64, want[i]);
            assert!(
                (gv - wv).abs() <= 1e-3 * (1.0 + wv.abs()),
                "{} (free {free}): GPU {gv} vs CPU {wv}",
                names[i]
            );
        }
    }
    // Gradients of the total (free nats 0): GPU backward vs central differences of the CPU
    // reference with the base point's stop-gradient values held fixed, for every entry of
    // every parameter tensor (17 482 of them).
    let scales = [1.0, 1.0, 1.0, 0.5, 0.1, 0.5];
    let tape = g.tape().expect("tape");
    let (total, _, _) = wm.losses(&batch, None, seed, step).expect("losses");
    tape.backward(&total).expect("backward");
    let (_, base) = run(&params, 0.0, None);
    let total_of = |p: &P| -> f64 {
        let (l, _) = run(p, 0.0, Some(&base));
        l.iter().zip(scales).map(|(v, s)| v * s).sum()
    };
    let mut checked = 0;
    let mut worst = 0.0f64;
    let mut pp = params.clone();
    for t in wm.params.group.params() {
        let grad = t.grad().expect("grad").to_vec().expect("read");
        for (i, &gi) in grad.iter().enumerate() {
            let h = 1e-4;
            let x0 = params[t.name()].data[i];
            pp.get_mut(t.name()).expect("p").data[i] = x0 + h;
            let up = total_of(&pp);
            pp.get_mut(t.name()).expect("p").data[i] = x0 - h;
            let down = total_of(&pp);
            pp.get_mut(t.name()).expect("p").data[i] = x0;
            let num = (up - down) / (2.0 * h);
            let got = gi as f64;
            let err = (got - num).abs() / (1e-3 + num.abs());
            worst = worst.max(err);
            assert!(
                (got - num).abs() <= 1e-5 + 5e-3 * num.abs(),
                "d total / d {}[{i}]: GPU {got} vs CPU finite difference {num}",
                t.name()
            );
            checked += 1;
        }
    }
    eprintln!("{checked} gradient entries, worst |GPU − FD| / (1e-3 + |FD|) = {worst:.2e}");
    assert_eq!(checked, wm.params.group.numel());
}
