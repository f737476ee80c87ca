//! The tape, the buffer pool and Adam: no-grad and detach, disjoint parameter groups, flat
//! memory over 1000 steps, no new buffers in steady state, Adam vs the CPU, a handful of
//! dispatches per optimizer step, and a 2-layer MLP trained to the same loss on GPU and CPU.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuAdam, CpuTensor};
use emerald_wgpu::engine::ops::{self, BinaryOp, ReduceOp, UnaryOp};
use emerald_wgpu::engine::optim::{AdamConfig, ParamGroup, ParamInit};
use emerald_wgpu::{Gpu, Tensor};

#[test]
fn no_grad_and_detach_stop_recording() {
    let Some(g) = gpu() else { return };
    let w = g.param("w", &[3], &[1.0, 2.0, 3.0]).expect("w");
    // No tape: nothing recorded, output needs no grad.
    let y = w.exp().expect("exp");
    assert!(!y.requires_grad());
    let tape = g.tape().expect("tape");
    let a = w.exp().expect("exp");
    assert!(a.requires_grad());
    let b = g.no_grad(|| w.exp()).expect("exp");
    assert!(!b.requires_grad());
    let c = w.detach().exp().expect("exp");
    assert!(!c.requires_grad());
    assert_eq!(g.tape_len(), 1);
    let loss = ops::sum_all(&a.add(&c).expect("add")).expect("sum");
    tape.backward(&loss).expect("backward");
    // d/dw Σ(exp(w) + exp(sg(w))) = exp(w) only.
    let gw = read(&w.grad().expect("grad"));
    for (gv, wv) in gw.iter().zip([1.0f32, 2.0, 3.0]) {
        assert!(
            (gv - wv.exp()).abs() < 1e-5 * wv.exp(),
            "{gv} vs {}",
            wv.exp()
        );
    }
    assert_eq!(g.tape_len(), 0);
    // A second tape while one is open is an error, and backward of a constant is too.
    let t1 = g.tape().expect("tape");
    assert!(g.tape().is_err());
    let k = g.zeros(&[1]).expect("k");
    assert!(t1.backward(&k).is_err());
}

#[test]
fn two_losses_fill_only_their_own_parameter_groups() {
    let Some(g) = gpu() else { return };
    let a = g.param("a", &[2], &[1.0, 2.0]).expect("a");
    let b = g.param("b", &[2], &[3.0, 4.0]).expect("b");
    let tape = g.tape().expect("tape");
    // Both losses depend on both parameters.
    let prod = a.mul(&b).expect("mul");
    let l1 = ops::sum_all(&prod).expect("l1");
    let l2 = ops::sum_all(&prod.square().expect("sq")).expect("l2");
    tape.backward_groups(&[
        (&l1, Some(std::slice::from_ref(&a))),
        (&l2, Some(std::slice::from_ref(&b))),
    ])
    .expect("backward");
    // dl1/da = b; dl2/db = 2·(ab)·a.
    assert_eq!(read(&a.grad().expect("a")), vec![3.0, 4.0]);
    assert_eq!(
        read(&b.grad().expect("b")),
        vec![2.0 * 3.0 * 1.0, 2.0 * 8.0 * 2.0]
    );
}

#[test]
fn gradients_accumulate_until_cleared() {
    let Some(g) = gpu() else { return };
    let group = ParamGroup::new(
        &g,
        "acc",
        vec![ParamInit {
            name: "w",
            shape: &[2],
            values: vec![1.0, 1.0],
        }],
    )
    .expect("group");
    let w = &group.params()[0];
    for _ in 0..3 {
        let tape = g.tape().expect("tape");
        tape.backward(&ops::sum_all(&w.mul_scalar(2.0).expect("m")).expect("s"))
            .expect("b");
    }
    assert_eq!(read(&w.grad().expect("g")), vec![6.0, 6.0]);
    group.zero_grad().expect("zero");
    assert_eq!(read(&w.grad().expect("g")), vec![0.0, 0.0]);
}

/// The sweep adds a group's gradients six a dispatch (`accumulate_parts`), sending a batch
/// early when a parameter comes back (its second gradient must follow its first): 13
/// parameters, w_0 reached six times (in w_0², w_0³ and c·w_0), give the gradients of the
/// reference in at most 8 dispatches of `accumulate_parts` and none of `accumulate`, instead
/// of 18 of `accumulate`.
#[test]
fn a_groups_gradients_are_added_six_a_dispatch_and_in_order() {
    let Some(g) = gpu() else { return };
    let names: Vec<String> = (0..13).map(|i| format!("w{i}")).collect();
    let sizes: Vec<[usize; 1]> = (0..13).map(|i| [1 + 3 * i]).collect();
    let inits = (0..13)
        .map(|i| ParamInit {
            name: &names[i],
            shape: &sizes[i],
            values: (0..sizes[i][0])
                .map(|j| 0.5 + (i + j) as f32 * 0.01)
                .collect(),
        })
        .collect();
    let group = ParamGroup::new(&g, "many", inits).expect("group");
    let ps = group.params();
    let tape = g.tape().expect("tape");
    // loss = Σ_i Σ (c_i · w_i) + Σ w_0² + Σ w_0³ (w_0 reached three times).
    let mut loss = ops::sum_all(&ps[0].mul(&ps[0]).expect("sq")).expect("s");
    loss = loss
        .add(&ops::sum_all(&ps[0].mul(&ps[0]).expect("a").mul(&ps[0]).expect("b")).expect("s"))
        .expect("add");
    for (i, p) in ps.iter().enumerate() {
        let term = ops::sum_all(&p.mul_scalar(i as f32 + 1.0).expect("m")).expect("s");
        loss = loss.add(&term).expect("add");
    }
    g.profile_start().expect("profile");
    tape.backward(&loss).expect("backward");
    let prof = g.profile_take();
    let count = |k: &str| {
        prof.iter()
            .find(|t| t.kernel == k)
            .map_or(0, |t| t.dispatches)
    };
    assert_eq!(count("elementwise::accumulate"), 0, "{prof:?}");
    let batched = count("concat::accumulate_parts");
    assert!(
        (3..=8).contains(&batched),
        "{batched} accumulate_parts dispatches: {prof:?}"
    );
    for (i, p) in ps.iter().enumerate() {
        let got = read(&p.grad().expect("grad"));
        let w: Vec<f32> = (0..sizes[i][0])
            .map(|j| 0.5 + (i + j) as f32 * 0.01)
            .collect();
        for (j, &gj) in got.iter().enumerate() {
            let x = f64::from(w[j]);
            let extra = if i == 0 { 2.0 * x + 3.0 * x * x } else { 0.0 };
            let want = i as f64 + 1.0 + extra;
            assert!(
                (f64::from(gj) - want).abs() <= 1e-5 * want.abs(),
                "w{i}[{j}]: {gj} against {want}"
            );
        }
    }
}

/// A 2-layer MLP regression problem: x (64, 8), target (64, 1).
struct Problem {
    x: CpuTensor,
    t: CpuTensor,
    w1: CpuTensor,
    b1: CpuTensor,
    w2: CpuTensor,
    b2: CpuTensor,
}

fn problem() -> Problem {
    let mut r = rng(80);
    let x = cpu_rand(&mut r, &[64, 8], -1.0, 1.0);
    let t = CpuTensor::new(
        &[64, 1],
        (0..64)
            .map(|i| (x.data[i * 8] * 2.0).sin() + x.data[i * 8 + 3] * x.data[i * 8 + 5])
            .collect(),
    );
    Problem {
        w1: cpu_rand(&mut r, &[8, 32], -0.5, 0.5),
        b1: cpu_rand(&mut r, &[32], -0.1, 0.1),
        w2: cpu_rand(&mut r, &[32, 1], -0.5, 0.5),
        b2: CpuTensor::zeros(&[1]),
        x,
        t,
    }
}

fn gpu_group(g: &Gpu, p: &Problem) -> ParamGroup {
    let init = |name, t: &CpuTensor| ParamInit {
        name,
        shape: &[],
        values: t.to_f32(),
    };
    let mut inits = vec![
        init("w1", &p.w1),
        init("b1", &p.b1),
        init("w2", &p.w2),
        init("b2", &p.b2),
    ];
    let shapes = [
        p.w1.shape.clone(),
        p.b1.shape.clone(),
        p.w2.shape.clone(),
        p.b2.shape.clone(),
    ];
    for (i, s) in inits.iter_mut().zip(shapes.iter()) {
        i.shape = s;
    }
    ParamGroup::new(g, "mlp", inits).expect("group")
}

/// One GPU training step; returns the loss tensor (read it to sync).
fn gpu_step(g: &Gpu, group: &mut ParamGroup, x: &Tensor, t: &Tensor, cfg: &AdamConfig) -> Tensor {
    let ps = group.params().to_vec();
    let tape = g.tape().expect("tape");
    let h = x
        .matmul(&ps[0])
        .and_then(|h| h.add(&ps[1]))
        .and_then(|h| h.tanh())
        .expect("hidden");
    let y = h.matmul(&ps[2]).and_then(|y| y.add(&ps[3])).expect("out");
    let loss = ops::mean_all(&y.sub(t).and_then(|d| d.square()).expect("sq")).expect("mean");
    tape.backward(&loss).expect("backward");
    group.adam_step(cfg).expect("adam");
    loss
}

fn cpu_loss_and_grads(p: &Problem) -> (f64, Vec<CpuTensor>) {
    let pre = cpu::binary(
        &cpu::matmul(&p.x, &p.w1, false, false),
        &p.b1,
        BinaryOp::Add,
    );
    let h = cpu::unary(&pre, UnaryOp::Tanh);
    let y = cpu::binary(&cpu::matmul(&h, &p.w2, false, false), &p.b2, BinaryOp::Add);
    let d = cpu::binary(&y, &p.t, BinaryOp::Sub);
    let n = d.numel() as f64;
    let loss = d.data.iter().map(|v| v * v).sum::<f64>() / n;
    let dy = CpuTensor::new(&d.shape, d.data.iter().map(|v| 2.0 * v / n).collect());
    let (dh, dw2) = cpu::matmul_backward(&h, &p.w2, false, false, &dy);
    let db2 = cpu::reduce(&dy, 0, ReduceOp::Sum, false);
    let dpre = cpu::unary_backward(&pre, &dh, UnaryOp::Tanh);
    let (_, dw1) = cpu::matmul_backward(&p.x, &p.w1, false, false, &dpre);
    let db1 = cpu::reduce(&dpre, 0, ReduceOp::Sum, false);
    (loss, vec![dw1, db1, dw2, db2])
}

#[test]
fn mlp_trained_with_adam_reaches_the_same_loss_on_gpu_and_cpu() {
    let Some(g) = gpu() else { return };
    let mut p = problem();
    let cfg = AdamConfig {
        lr: 1e-2,
        clip: Some(1.0),
        ..AdamConfig::default()
    };
    let mut group = gpu_group(&g, &p);
    let x = g.upload("x", &p.x.shape, &p.x.to_f32()).expect("x");
    let t = g.upload("t", &p.t.shape, &p.t.to_f32()).expect("t");
    let mut adam = CpuAdam::new(8 * 32 + 32 + 32 + 1);
    let (mut first, mut last_gpu, mut last_cpu) = (0.0, 0.0, 0.0);
    for step in 0..200 {
        let loss = gpu_step(&g, &mut group, &x, &t, &cfg).item().expect("loss") as f64;
        let (cpu_loss, grads) = cpu_loss_and_grads(&p);
        let mut flat: Vec<f64> = [&p.w1, &p.b1, &p.w2, &p.b2]
            .iter()
            .flat_map(|t| t.data.clone())
            .collect();
        let gflat: Vec<f64> = grads.iter().flat_map(|t| t.data.clone()).collect();
        adam.step(
            &mut flat,
            &gflat,
            cfg.lr as f64,
            cfg.beta1 as f64,
            cfg.beta2 as f64,
            cfg.eps as f64,
            cfg.clip.map(|c| c as f64),
        );
        let mut off = 0;
        for t in [&mut p.w1, &mut p.b1, &mut p.w2, &mut p.b2] {
            let n = t.numel();
            t.data.copy_from_slice(&flat[off..off + n]);
            off += n;
        }
        if step == 0 {
            first = loss;
            assert!(
                (loss - cpu_loss).abs() < 1e-5 * (1.0 + cpu_loss),
                "step 0: {loss} vs {cpu_loss}"
            );
        }
        last_gpu = loss;
        last_cpu = cpu_loss;
    }
    assert!(
        last_cpu < first * 0.2,
        "training must make progress: {first} → {last_cpu}"
    );
    // f32 vs f64 over 200 Adam steps: trajectories drift by rounding, losses agree to 2 %.
    assert!(
        (last_gpu - last_cpu).abs() <= 0.02 * last_cpu + 1e-4,
        "GPU {last_gpu} vs CPU {last_cpu}"
    );
    // The parameters agree too.
    let w2 = read(&group.params()[2]);
    assert_close("w2 after training", &w2, &p.w2, 2e-3, 2e-2);
}

#[test]
fn steady_state_steps_allocate_no_buffers_and_memory_stays_flat_over_1000_steps() {
    let Some(g) = gpu() else { return };
    let p = problem();
    let cfg = AdamConfig::default();
    let mut group = gpu_group(&g, &p);
    let x = g.upload("x", &p.x.shape, &p.x.to_f32()).expect("x");
    let t = g.upload("t", &p.t.shape, &p.t.to_f32()).expect("t");
    gpu_step(&g, &mut group, &x, &t, &cfg)
        .item()
        .expect("step 1");
    let after_one = g.pool_stats();
    gpu_step(&g, &mut group, &x, &t, &cfg)
        .item()
        .expect("step 2");
    let after_two = g.pool_stats();
    assert_eq!(
        after_two.created, after_one.created,
        "the second identical step allocated new buffers"
    );
    assert_eq!(after_two.staging_created, after_one.staging_created);
    for _ in 0..998 {
        gpu_step(&g, &mut group, &x, &t, &cfg).item().expect("step");
    }
    let end = g.pool_stats();
    assert_eq!(
        end.created, after_one.created,
        "buffers created during 1000 steps"
    );
    assert_eq!(end.total_bytes, after_one.total_bytes);
    assert_eq!(end.live_bytes, after_two.live_bytes);
    assert_eq!(g.tape_len(), 0);
}

#[test]
fn abandoned_tape_releases_its_activations() {
    let Some(g) = gpu() else { return };
    let w = g.param("w", &[1024], &vec![0.5; 1024]).expect("w");
    let before = g.pool_stats().live_bytes;
    {
        let _tape = g.tape().expect("tape");
        let mut h = w.clone();
        for _ in 0..10 {
            h = h.tanh().expect("tanh");
        }
        drop(h);
        assert!(
            g.pool_stats().live_bytes > before,
            "the tape holds activations"
        );
    }
    assert_eq!(g.tape_len(), 0);
    assert_eq!(
        g.pool_stats().live_bytes,
        before,
        "dropping the tape freed them"
    );
}

#[test]
fn adam_matches_cpu_and_three_groups_take_nine_dispatches() {
    let Some(g) = gpu() else { return };
    let mut r = rng(81);
    let sizes: [&[usize]; 3] = [&[17, 3], &[5], &[257]];
    let mut groups = Vec::new();
    let mut cpu_state = Vec::new();
    for gi in 0..3 {
        let vals: Vec<Vec<f32>> = sizes
            .iter()
            .map(|s| rand_vec(&mut r, s.iter().product(), -1.0, 1.0))
            .collect();
        let inits = sizes
            .iter()
            .zip(&vals)
            .map(|(s, v)| ParamInit {
                name: "p",
                shape: s,
                values: v.clone(),
            })
            .collect();
        groups.push(ParamGroup::new(&g, &format!("group{gi}"), inits).expect("group"));
        cpu_state.push((
            vals.concat()
                .iter()
                .map(|&v| v as f64)
                .collect::<Vec<f64>>(),
            CpuAdam::new(51 + 5 + 257),
        ));
    }
    let cfgs = [
        AdamConfig {
            lr: 1e-2,
            clip: Some(0.5),
            ..AdamConfig::default()
        },
        AdamConfig {
            lr: 3e-4,
            eps: 1e-5,
            clip: Some(100.0),
            ..AdamConfig::default()
        },
        AdamConfig {
            lr: 1e-3,
            beta1: 0.8,
            clip: None,
            ..AdamConfig::default()
        },
    ];
    for step in 0..5 {
        let mut grads = Vec::new();
        for group in &groups {
            let tape = g.tape().expect("tape");
            let mut terms = Vec::new();
            let mut gflat = Vec::new();
            for p in group.params() {
                let w: Vec<f32> = rand_vec(&mut r, p.numel(), -2.0, 2.0);
                gflat.extend(w.iter().map(|&v| v as f64));
                let wt = g.upload("w", p.shape(), &w).expect("w");
                terms.push(ops::sum_all(&p.mul(&wt).expect("m")).expect("s"));
            }
            let loss = terms[0]
                .add(&terms[1])
                .and_then(|l| l.add(&terms[2]))
                .expect("loss");
            tape.backward(&loss).expect("backward");
            grads.push(gflat);
        }
        let before = g.exec_stats().dispatches;
        for (group, cfg) in groups.iter_mut().zip(&cfgs) {
            group.adam_step(cfg).expect("adam");
        }
        let used = g.exec_stats().dispatches - before;
        assert_eq!(
            used, 9,
            "three groups of three parameters: 3 dispatches each"
        );
        for (gi, group) in groups.iter().enumerate() {
            let cfg = &cfgs[gi];
            let (vals, adam) = &mut cpu_state[gi];
            let norm = adam.step(
                vals,
                &grads[gi],
                cfg.lr as f64,
                cfg.beta1 as f64,
                cfg.beta2 as f64,
                cfg.eps as f64,
                cfg.clip.map(|c| c as f64),
            );
            let got_norm = group.last_grad_norm().expect("norm") as f64;
            assert!(
                (got_norm - norm).abs() < 1e-5 * norm,
                "norm {got_norm} vs {norm}"
            );
            let got: Vec<f32> = group.params().iter().flat_map(read).collect();
            assert_close(
                &format!("group {gi} step {step}"),
                &got,
                &CpuTensor::new(&[vals.len()], vals.clone()),
                1e-6,
                1e-5,
            );
            assert!(
                read(group.flat_grad(0).expect("grad"))
                    .iter()
                    .all(|&v| v == 0.0),
                "gradients cleared"
            );
        }
    }
}

#[test]
fn non_finite_gradients_skip_the_update() {
    let Some(g) = gpu() else { return };
    let mut group = ParamGroup::new(
        &g,
        "nan",
        vec![ParamInit {
            name: "w",
            shape: &[3],
            values: vec![1.0, 2.0, 3.0],
        }],
    )
    .expect("group");
    let w = group.params()[0].clone();
    let tape = g.tape().expect("tape");
    let bad = g.upload("bad", &[3], &[f32::NAN, 1.0, 1.0]).expect("bad");
    tape.backward(&ops::sum_all(&w.mul(&bad).expect("m")).expect("s"))
        .expect("b");
    group.adam_step(&AdamConfig::default()).expect("adam");
    assert_eq!(read(&w), vec![1.0, 2.0, 3.0]);
    assert!(group.last_grad_norm().expect("norm").is_nan());
    assert_eq!(read(&w.grad().expect("g")), vec![0.0, 0.0, 0.0]);
}
