//! The actor-critic and imagination (issue 6): a tiny agent training step, the imagination
//! caches against a host construction, the slow critic's EMA, and memory over a long rollout.

mod model_ref;

use emerald_wgpu::agent::{ActorCritic, Agent, AgentConfig, imagine_with, starts, starts_from};
use emerald_wgpu::model::{Memory, Posterior, WmConfig};
use emerald_wgpu::nn::BlockKv;

fn values(p: &emerald_wgpu::nn::Params) -> Vec<f32> {
    p.group
        .params()
        .iter()
        .flat_map(|t| t.to_vec().expect("read"))
        .collect()
}

/// The tiny agent (horizon 5, `actor_wait`) with learning rates large enough that one step
/// visibly moves every group, and a batch (2, 12) for it.
fn tiny_agent(g: &emerald_wgpu::Gpu, actor_wait: u64) -> (Agent, emerald_wgpu::model::Batch) {
    let cfg = WmConfig::tiny();
    let mut ac_cfg = AgentConfig::paper();
    ac_cfg.horizon = 5;
    ac_cfg.actor_adam.lr = 1e-2;
    ac_cfg.critic_adam.lr = 1e-2;
    ac_cfg.actor_wait = actor_wait;
    let agent = Agent::new(g, cfg.clone(), ac_cfg, 5).expect("agent");
    let b = model_ref::batch(g, &cfg, 2, 12, 11);
    (agent, b)
}

#[test]
fn tiny_agent_step_updates_every_network_and_reports_finite_values() {
    let Some(g) = model_ref::gpu() else { return };
    let (mut agent, b) = tiny_agent(&g, 0);
    let before = (
        values(&agent.wm.params),
        values(&agent.ac.actor_params),
        values(&agent.ac.critic_params),
        values(&agent.ac.slow_params),
    );
    assert_eq!(before.2, before.3, "the slow critic starts as a copy");
    let mut memory: Option<Memory> = None;
    for step in 0..2 {
        let (r, m) = agent
            .train_step(&b, memory.as_ref(), 1, step)
            .expect("step");
        eprintln!("step {step}: {r:?}");
        for v in [
            r.wm.total, r.actor, r.critic, r.entropy, r.ret, r.reward, r.scale,
        ] {
            assert!(v.is_finite(), "{r:?}");
        }
        // Entropy of a 3-way policy: within (0, ln 3].
        assert!(r.entropy > 0.0 && r.entropy <= 3f32.ln() + 1e-5, "{r:?}");
        assert!(r.scale >= 1.0, "S = max(1, P_hi − P_lo): {r:?}");
        memory = Some(m);
    }
    let after = (
        values(&agent.wm.params),
        values(&agent.ac.actor_params),
        values(&agent.ac.critic_params),
        values(&agent.ac.slow_params),
    );
    assert_ne!(before.0, after.0, "world model unchanged");
    assert_ne!(before.1, after.1, "actor unchanged");
    assert_ne!(before.2, after.2, "critic unchanged");
    assert_ne!(before.3, after.3, "slow critic unchanged");
}

/// `agent.actor_wait`: the first updates train the world model alone (the actor, critic
/// and slow critic untouched, their figures NaN), then the actor-critic starts.
#[test]
fn actor_wait_trains_the_world_model_alone_first() {
    let Some(g) = model_ref::gpu() else { return };
    let (mut agent, b) = tiny_agent(&g, 2);
    let snapshot = |a: &Agent| {
        (
            values(&a.wm.params),
            values(&a.ac.actor_params),
            values(&a.ac.critic_params),
            values(&a.ac.slow_params),
        )
    };
    let mut memory: Option<Memory> = None;
    for step in 0..3 {
        let before = snapshot(&agent);
        let (r, m) = agent
            .train_step(&b, memory.as_ref(), 1, step)
            .expect("step");
        memory = Some(m);
        let after = snapshot(&agent);
        assert!(
            r.wm.total.is_finite() && r.grad_norms[0].is_finite(),
            "{r:?}"
        );
        assert_ne!(before.0, after.0, "step {step}: world model unchanged");
        if step < 2 {
            assert!(
                !r.actor_trained && r.actor.is_nan() && r.entropy.is_nan(),
                "{r:?}"
            );
            assert_eq!(
                before.1, after.1,
                "step {step}: the actor moved while waiting"
            );
            assert_eq!(
                before.2, after.2,
                "step {step}: the critic moved while waiting"
            );
            assert_eq!(
                before.3, after.3,
                "step {step}: the slow critic moved while waiting"
            );
        } else {
            assert!(
                r.actor_trained && r.actor.is_finite() && r.entropy > 0.0,
                "{r:?}"
            );
            assert_ne!(before.1, after.1, "step {step}: actor unchanged");
            assert_ne!(before.2, after.2, "step {step}: critic unchanged");
        }
    }
}

#[test]
fn slow_critic_is_an_exact_ema_of_the_critic() {
    let Some(g) = model_ref::gpu() else { return };
    let cfg = WmConfig::tiny();
    let ac = ActorCritic::new(&g, &cfg, 9).expect("ac");
    // Make the critic differ from its copy: shift every parameter by its index.
    for (i, t) in ac.critic_params.group.params().iter().enumerate() {
        let v: Vec<f32> = t
            .to_vec()
            .expect("read")
            .iter()
            .map(|x| x + i as f32 * 0.25 + 1.0)
            .collect();
        t.overwrite(&v).expect("write");
    }
    let fast = values(&ac.critic_params);
    let slow0 = values(&ac.slow_params);
    ac.update_slow(0.02).expect("ema");
    let slow1 = values(&ac.slow_params);
    for ((s1, s0), f) in slow1.iter().zip(&slow0).zip(&fast) {
        let want = s0 + 0.02 * (f - s0);
        assert!(
            (s1 - want).abs() <= 1e-6 * (1.0 + want.abs()),
            "{s1} vs {want}"
        );
    }
}

/// Keys of value 1000·b + position + 1 (memory positions first), flags chosen per position:
/// the caches are read back and compared with the windows built on the host.
#[test]
fn imagination_caches_are_the_windows_before_each_start() {
    let Some(g) = model_ref::gpu() else { return };
    let (b, th, t, w, c) = (2, 3, 6, 2, 4);
    let s = th + t;
    let kv: Vec<f32> = (0..b * s * w)
        .map(|i| (1000 * (i / (s * w)) + (i / w) % s + 1) as f32)
        .collect();
    let fl: Vec<f32> = (0..b * s)
        .map(|i| if i % s == 4 || i == s + 1 { 1.0 } else { 0.0 })
        .collect();
    let k = g.upload("k", &[b, s, w], &kv).expect("k");
    let flags = g.upload("flags", &[b, s], &fl).expect("flags");
    let zero = |shape: &[usize]| g.zeros(shape).expect("zeros");
    let post = Posterior {
        z: zero(&[b, t, 1, 1, 2]),
        // h names its position: 100·b + t in each of its w values.
        h: g.upload(
            "h",
            &[b, t, w],
            &(0..b * t * w)
                .map(|i| (100 * (i / (t * w)) + (i / w) % t) as f32)
                .collect::<Vec<_>>(),
        )
        .expect("h"),
        kv: Memory {
            blocks: vec![BlockKv { k: k.clone(), v: k }],
            flags,
            last_z: None,
        },
    };
    let cont = zero(&[b, t]);
    // `starts` (first 0) and `starts_from` at later first positions.
    for (first, stride) in [(0, 1), (0, 2), (0, 4), (1, 2), (5, 6), (3, 1)] {
        let st = if first == 0 {
            starts(&post, &cont, c, stride).expect("starts")
        } else {
            starts_from(&post, &cont, c, first, stride).expect("starts_from")
        };
        let nt = (t - first).div_ceil(stride);
        assert_eq!(st.len(), b * nt);
        let got_k = st.memory.blocks[0].k.to_vec().expect("k");
        let got_f = st.memory.flags.to_vec().expect("f");
        let got_h = st.h.to_vec().expect("h");
        for bi in 0..b {
            for (j, ti) in (first..t).step_by(stride).enumerate() {
                let n = bi * nt + j;
                assert_eq!(
                    got_h[n * w],
                    (100 * bi + ti) as f32,
                    "h of start b {bi} t {ti}"
                );
                let end = th + ti; // the start's own position, the window's last entry
                for i in 0..c {
                    let pos = end as i64 - (c - 1 - i) as i64;
                    let (want_k, want_f) = if pos >= 0 {
                        let p = pos as usize;
                        ((1000 * bi + p + 1) as f32, fl[bi * s + p])
                    } else {
                        // Padding: zeros, the last pad flagged.
                        (0.0, if pos == -1 { 1.0 } else { 0.0 })
                    };
                    assert_eq!(
                        got_k[(n * c + i) * w],
                        want_k,
                        "stride {stride} b {bi} t {ti} i {i}"
                    );
                    assert_eq!(
                        got_f[n * c + i],
                        want_f,
                        "flags stride {stride} b {bi} t {ti} i {i}"
                    );
                }
            }
        }
    }
}

#[test]
fn a_1000_step_rollout_keeps_the_pool_flat() {
    let Some(g) = model_ref::gpu() else { return };
    let cfg = WmConfig::tiny();
    let mut ac_cfg = AgentConfig::paper();
    ac_cfg.horizon = 1000;
    let agent = Agent::new(&g, cfg.clone(), ac_cfg, 2).expect("agent");
    let b = model_ref::batch(&g, &cfg, 2, 6, 11);
    let post = g
        .no_grad(|| agent.wm.losses_full(&b, None, 1, 0))
        .expect("observe")
        .posterior;
    let st = starts(&post, &b.continues, cfg.context, 1).expect("starts");
    drop(post);
    let mut marks = Vec::new();
    imagine_with(&agent.wm, &agent.ac, &st, &agent.cfg, 1, 0, 0, |s| {
        if s.k == 100 || s.k == 999 {
            g.sync()?;
            let p = g.pool_stats();
            marks.push((p.live_bytes, p.created));
        }
        Ok(())
    })
    .expect("rollout");
    eprintln!("(live bytes, buffers created) at steps 100 and 999: {marks:?}");
    assert_eq!(
        marks[0], marks[1],
        "the pool grew between steps 100 and 999"
    );
}
