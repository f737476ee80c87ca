//! A tiny imagination rollout and the actor-critic losses and gradients on the GPU equal the
//! same computation through the CPU reference ops in f64 (spec §7), with the same
//! counter-based random streams (action samples, MaskGIT samples and confidences).
//!
//! Tolerances: sampled actions and latents must be identical (a different draw would send
//! the trajectories apart; with 24-bit uniforms and f32 CDFs a flip needs a uniform within
//! ~1e-7 of a CDF step, which these seeds do not hit); deterministic states h and logits:
//! 1e-4 absolute + 1e-4 relative after up to 6 steps of f32 through the tiny transformer;
//! losses and diagnostics 1e-4 relative; gradients (f32 backward vs f64 central differences,
//! h = 1e-4): 1e-5 absolute + 5e-3 relative, as the world-model reference test.

mod model_ref;

use emerald_wgpu::Gpu;
use emerald_wgpu::Tensor;
use emerald_wgpu::agent::{Agent, AgentConfig, Starts, imagine, imagine_stream, starts};
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::model::WmConfig;
use model_ref::*;

fn host(t: &Tensor) -> CpuTensor {
    CpuTensor::from_f32(t.shape(), &t.to_vec().expect("read"))
}

fn close(what: &str, got: &CpuTensor, want: &CpuTensor, atol: f64, rtol: f64) {
    assert_eq!(got.shape, want.shape, "{what}: shape");
    for (i, (a, b)) in got.data.iter().zip(&want.data).enumerate() {
        assert!(
            (a - b).abs() <= atol + rtol * b.abs(),
            "{what}[{i}]: GPU {a} vs CPU {b}"
        );
    }
}

/// symexp(Σ softmax(l)·bins) per row of (…, 255).
fn twohot_mean(l: &CpuTensor) -> CpuTensor {
    let p = cpu::softmax(l, false);
    let rows = l.numel() / 255;
    let data = (0..rows)
        .map(|r| {
            let m: f64 = (0..255)
                .map(|i| p.data[r * 255 + i] * (-20.0 + i as f64 * 40.0 / 254.0))
                .sum();
            m.signum() * (m.abs().exp() - 1.0)
        })
        .collect();
    CpuTensor::new(&l.shape[..l.shape.len() - 1], data)
}

struct CpuTrajectory {
    z: Vec<CpuTensor>,
    h: Vec<CpuTensor>,
    a: Vec<CpuTensor>,
    logits: Vec<CpuTensor>,
}

/// The rollout of `imagine` restated: actor sample, projection, mixer, one transformer
/// query over the cache with the shifted flags, MaskGIT decoding, cache slid to C.
#[allow(clippy::too_many_arguments)]
fn cpu_imagine(
    wm: &P,
    actor: &P,
    cfg: &WmConfig,
    st: &Starts,
    horizon: usize,
    steps: usize,
    seed: u64,
    step: u64,
) -> CpuTrajectory {
    let n = st.len();
    let (w, c) = (cfg.width, cfg.context);
    let mut mem: CpuMemory = st
        .memory
        .blocks
        .iter()
        .map(|b| (host(&b.k), host(&b.v)))
        .collect();
    let mut flags = host(&st.memory.flags);
    let (mut z, mut h) = (host(&st.z), host(&st.h));
    let mut out = CpuTrajectory {
        z: vec![z.clone()],
        h: vec![h.clone()],
        a: vec![],
        logits: vec![],
    };
    for k in 0..horizon {
        let stream = |purpose: u32| imagine_stream(step, 0, k, purpose);
        let logits = head(actor, "actor", cfg, &z, &h);
        let a = cpu::categorical_sample(&logits, 0.01, seed, stream(0));
        let e = reshape(&proj(wm, "tssm.proj", cfg, &z), &[n, 1, w]);
        let x = mixer(wm, &e, &reshape(&a, &[n, 1, cfg.actions]));
        let all_flags = cpu::concat(&[&flags, &CpuTensor::zeros(&[n, 1])], 1);
        let (hn, full) = transformer(wm, cfg, &x, Some(&mem), &all_flags, true);
        mem = full
            .iter()
            .map(|(kk, vv)| (last(kk, c), last(vv, c)))
            .collect();
        flags = last(&all_flags, c);
        h = reshape(&hn, &[n, w]);
        let lat = latent(wm, cfg, &h);
        let zn = maskgit_decode(wm, cfg, &lat, steps, seed, |s, kind| {
            stream(1 + 2 * s as u32 + kind)
        });
        z = reshape(&zn, st.z.shape());
        out.z.push(z.clone());
        out.h.push(h.clone());
        out.a.push(a);
        out.logits.push(logits);
    }
    out
}

fn setup(g: &Gpu, steps: usize) -> (Agent, Starts, WmConfig) {
    let cfg = WmConfig::tiny();
    let mut ac = AgentConfig::paper();
    ac.horizon = 6;
    ac.mask_steps = steps;
    let agent = Agent::new(g, cfg.clone(), ac, 21).expect("agent");
    // The reward and value outputs start at zero (spec §7.1); give them values so returns,
    // quantiles, the scale and the advantages are all non-trivial.
    let fill = |t: &Tensor, salt: usize, amp: f32| {
        let v: Vec<f32> = (0..t.numel())
            .map(|i| (((i * 7919 + salt * 104_729) % 1000) as f32 / 1000.0 - 0.5) * amp)
            .collect();
        t.overwrite(&v).expect("overwrite");
    };
    let pick = |p: &emerald_wgpu::nn::Params, name: &str| p.get(name).expect("param").clone();
    fill(&pick(&agent.wm.params, "reward.out.weight"), 1, 2.0);
    fill(&pick(&agent.wm.params, "reward.out.bias"), 2, 2.0);
    fill(&pick(&agent.ac.critic_params, "critic.out.weight"), 3, 2.0);
    fill(&pick(&agent.ac.critic_params, "critic.out.bias"), 4, 2.0);
    fill(&pick(&agent.ac.slow_params, "critic.out.weight"), 5, 2.0);
    let b = batch(g, &cfg, 2, 6, 7);
    let post = g
        .no_grad(|| agent.wm.losses_full(&b, None, 4, 0))
        .expect("observe")
        .posterior;
    let st = starts(&post, &b.continues, cfg.context, 1).expect("starts");
    (agent, st, cfg)
}

#[test]
fn tiny_imagination_equals_the_cpu_reference() {
    let Some(g) = gpu() else { return };
    for steps in [3, 0] {
        let (agent, st, cfg) = setup(&g, steps);
        let (seed, step) = (8, 5);
        let tr = g
            .no_grad(|| imagine(&agent.wm, &agent.ac, &st, &agent.cfg, seed, step, 0))
            .expect("imagine");
        let wm = read_params(&agent.wm.params.group);
        let actor = read_params(&agent.ac.actor_params.group);
        let want = cpu_imagine(&wm, &actor, &cfg, &st, agent.cfg.horizon, steps, seed, step);
        for k in 0..agent.cfg.horizon {
            let what = |s: &str| format!("S {steps} step {k}: {s}");
            close(
                &what("policy logits"),
                &host(&tr.policy_logits[k]),
                &want.logits[k],
                1e-4,
                1e-4,
            );
            assert_eq!(host(&tr.actions[k]), want.a[k], "{}", what("actions"));
            close(&what("h"), &host(&tr.h[k + 1]), &want.h[k + 1], 1e-4, 1e-4);
            assert_eq!(host(&tr.z[k + 1]), want.z[k + 1], "{}", what("latents"));
        }
        // The rollout is not degenerate: actions and latents vary across starts and steps.
        let acts: Vec<usize> = want
            .a
            .iter()
            .flat_map(|a| cpu::argmax(a).data)
            .map(|x| x as usize)
            .collect();
        assert!(acts.iter().any(|&a| a != acts[0]), "all actions equal");
        assert_ne!(
            want.z[1], want.z[agent.cfg.horizon],
            "latents did not change"
        );
    }
}

#[test]
fn tiny_actor_critic_losses_and_gradients_equal_the_cpu_reference() {
    let Some(g) = gpu() else { return };
    let (agent, st, cfg) = setup(&g, 3);
    let (seed, step) = (8, 5);
    let acfg = agent.cfg;
    let (hh, n) = (acfg.horizon, st.len());
    // The trajectory the losses see (the same streams, so the same rollout).
    let tr = g
        .no_grad(|| imagine(&agent.wm, &agent.ac, &st, &acfg, seed, step, 0))
        .expect("imagine");
    let tape = g.tape().expect("tape");
    let l = agent.imagined_losses(&st, seed, step).expect("losses");
    let actor_params = agent.ac.actor_params.group.params().to_vec();
    let critic_params = agent.ac.critic_params.group.params().to_vec();
    let got = [
        l.actor.item().expect("a"),
        l.critic.item().expect("c"),
        l.entropy.item().expect("e"),
        l.ret.item().expect("r"),
        l.reward.item().expect("rw"),
        l.scale.item().expect("s"),
    ];
    let state = host(&agent.ac.retnorm);
    tape.backward_groups(&[
        (&l.actor, Some(&actor_params)),
        (&l.critic, Some(&critic_params)),
    ])
    .expect("backward");
    // CPU: heads on every imagined state, returns, normalisation, losses.
    let wm = read_params(&agent.wm.params.group);
    let actor = read_params(&agent.ac.actor_params.group);
    let critic = read_params(&agent.ac.critic_params.group);
    let slow = read_params(&agent.ac.slow_params.group);
    let zs: Vec<CpuTensor> = tr.z.iter().map(host).collect();
    let hs: Vec<CpuTensor> = tr.h.iter().map(host).collect();
    let acts: Vec<CpuTensor> = tr.actions.iter().map(host).collect();
    let per_state = |f: &dyn Fn(&CpuTensor, &CpuTensor) -> CpuTensor| -> CpuTensor {
        // (n, H + 1) of a per-state scalar.
        let cols: Vec<CpuTensor> = (0..=hh).map(|k| f(&zs[k], &hs[k])).collect();
        let mut out = CpuTensor::zeros(&[n, hh + 1]);
        for (k, c) in cols.iter().enumerate() {
            for i in 0..n {
                out.data[i * (hh + 1) + k] = c.data[i];
            }
        }
        out
    };
    let rew = per_state(&|z, h| twohot_mean(&head(&wm, "reward", &cfg, z, h)));
    let con = per_state(&|z, h| reshape(&head(&wm, "continue", &cfg, z, h), &[n]));
    let val = per_state(&|z, h| twohot_mean(&head(&critic, "critic", &cfg, z, h)));
    let slow_v = per_state(&|z, h| twohot_mean(&head(&slow, "critic", &cfg, z, h)));
    let (ret, wt) = cpu::lambda_returns(
        &rew,
        &con,
        &host(&st.cont0),
        &val,
        acfg.gamma as f64,
        acfg.lambda as f64,
    );
    let norm = cpu::return_norm(&ret, [0.0; 5], (0.05, 0.95), 0.01, 1.0);
    let scale = norm[2];
    let count = (n * hh) as f64;
    let actor_loss = |pa: &P| -> (f64, f64) {
        let (mut obj, mut ent_sum) = (0.0, 0.0);
        for k in 0..hh {
            let logits = head(pa, "actor", &cfg, &zs[k], &hs[k]);
            let lp = cpu::categorical_log_prob(&logits, &acts[k], 0.01);
            let ent = cpu::categorical_entropy(&logits, 0.01);
            for i in 0..n {
                let adv = (ret.data[i * hh + k] - val.data[i * (hh + 1) + k]) / scale;
                obj += wt.data[i * hh + k] * (lp.data[i] * adv + acfg.entropy as f64 * ent.data[i]);
                ent_sum += ent.data[i];
            }
        }
        (-obj / count, ent_sum / count)
    };
    let critic_loss = |pc: &P| -> f64 {
        let mut sum = 0.0;
        for k in 0..hh {
            let logits = head(pc, "critic", &cfg, &zs[k], &hs[k]);
            let col = |t: &CpuTensor, w: usize| {
                CpuTensor::new(&[n], (0..n).map(|i| t.data[i * w + k]).collect())
            };
            let fit_r = cpu::symlog_twohot_loss(&logits, &col(&ret, hh));
            let fit_s = cpu::symlog_twohot_loss(&logits, &col(&slow_v, hh + 1));
            for i in 0..n {
                sum += wt.data[i * hh + k] * (fit_r.data[i] + acfg.slow_reg as f64 * fit_s.data[i]);
            }
        }
        sum / count
    };
    let (la, ent) = actor_loss(&actor);
    let mean_ret = ret.data.iter().sum::<f64>() / count;
    let mean_rew = (0..n)
        .flat_map(|i| (1..=hh).map(move |k| (i, k)))
        .map(|(i, k)| rew.data[i * (hh + 1) + k])
        .sum::<f64>()
        / count;
    let want = [la, critic_loss(&critic), ent, mean_ret, mean_rew, scale];
    eprintln!("GPU {got:?}\nCPU {want:?}");
    let names = ["actor", "critic", "entropy", "return", "reward", "scale"];
    for i in 0..6 {
        assert!(
            (got[i] as f64 - want[i]).abs() <= 1e-6 + 1e-4 * want[i].abs(),
            "{}: GPU {} vs CPU {}",
            names[i],
            got[i],
            want[i]
        );
    }
    for (i, v) in norm.iter().enumerate() {
        assert!(
            (state.data[i] - v).abs() <= 1e-6 + 1e-5 * v.abs(),
            "retnorm[{i}]: {} vs {v}",
            state.data[i]
        );
    }
    // The trajectories include terminations and non-trivial returns.
    assert!(wt.data.contains(&0.0) || st.cont0.to_vec().expect("c0").contains(&0.0));
    // Gradients: every actor and critic parameter entry vs central differences.
    let mut checked = 0;
    for (params, host_p, is_actor) in [
        (&actor_params, &actor, true),
        (&critic_params, &critic, false),
    ] {
        let mut pp = host_p.clone();
        for t in params {
            let grad = t.grad().expect("grad").to_vec().expect("read");
            for (i, &gi) in grad.iter().enumerate() {
                let h = 1e-4;
                let x0 = host_p[t.name()].data[i];
                let mut eval = |x: f64| {
                    pp.get_mut(t.name()).expect("p").data[i] = x;
                    if is_actor {
                        actor_loss(&pp).0
                    } else {
                        critic_loss(&pp)
                    }
                };
                let num = (eval(x0 + h) - eval(x0 - h)) / (2.0 * h);
                eval(x0);
                assert!(
                    (gi as f64 - num).abs() <= 1e-5 + 5e-3 * num.abs(),
                    "d loss / d {}[{i}]: GPU {gi} vs CPU finite difference {num}",
                    t.name()
                );
                checked += 1;
            }
        }
    }
    eprintln!("{checked} gradient entries checked");
}
