//! Relative-position attention (spec emerald.md §4.2–4.4): GPU vs CPU forward with the
//! context window, is_first flags (both variants), cached keys and dropout; all six gradients
//! vs the CPU and finite differences; the imagination shape (T = 1 over N caches); the ring
//! cache (keys rotated in place) against the CPU on the logical order; a full-size training
//! segment.
//!
//! Tolerance: scores are 2·D-term f32 dot products, then a softmax and a (C + 1)-term
//! weighted sum: 1e-5 absolute + 1e-4 relative on outputs; gradients sum over up to B·T
//! queries: 1e-5·(1 + n/64) absolute + 1e-4 relative.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops::{self, RelAttention};
use emerald_wgpu::engine::rng;
use emerald_wgpu::{Gpu, Tensor};

struct Case {
    b: usize,
    t: usize,
    th: usize,
    heads: usize,
    d: usize,
    ctx: usize,
    shifted: bool,
    drop: f32,
}

type Inputs = (Vec<(Tensor, CpuTensor)>, Tensor, CpuTensor);

fn inputs(g: &Gpu, r: &mut rand::rngs::StdRng, c: &Case) -> Inputs {
    let (s, hd) = (c.th + c.t, c.heads * c.d);
    let shapes = [
        vec![c.b, c.t, hd],
        vec![c.b, s, hd],
        vec![c.b, s, hd],
        vec![s, hd],
        vec![hd],
        vec![hd],
    ];
    let ts = shapes
        .iter()
        .map(|sh| param_pair(g, r, sh, -1.0, 1.0))
        .collect();
    let fv: Vec<f32> = rand_vec(r, c.b * s, 0.0, 1.0)
        .into_iter()
        .map(|x| if x < 0.1 { 1.0 } else { 0.0 })
        .collect();
    (
        ts,
        g.upload("flags", &[c.b, s], &fv).expect("flags"),
        CpuTensor::from_f32(&[c.b, s], &fv),
    )
}

fn cfg(c: &Case) -> RelAttention {
    RelAttention {
        heads: c.heads,
        context: c.ctx,
        shifted: c.shifted,
        dropout: c.drop,
        seed: 4,
        stream: 2,
    }
}

fn cases() -> Vec<Case> {
    let c = |b, t, th, heads, d, ctx, shifted, drop| Case {
        b,
        t,
        th,
        heads,
        d,
        ctx,
        shifted,
        drop,
    };
    vec![
        c(1, 1, 0, 1, 1, 0, false, 0.0),
        c(2, 3, 0, 2, 3, 2, false, 0.0),
        c(1, 5, 4, 1, 4, 3, true, 0.0),
        c(2, 17, 8, 2, 4, 64, false, 0.0),
        c(2, 9, 5, 3, 2, 4, false, 0.3),
        c(3, 1, 17, 2, 4, 8, true, 0.0),
    ]
}

/// Every `attention` variant (launch shapes), by name.
fn attention_variants() -> Vec<&'static str> {
    emerald_wgpu::engine::variants::family("attention")
        .expect("attention family")
        .variants
        .iter()
        .map(|v| v.name)
        .collect()
}

#[test]
fn forward_matches_cpu_for_every_variant() {
    let Some(g) = gpu() else { return };
    for v in attention_variants() {
        g.force_kernels(&format!("attention={v}")).expect("force");
        forward_matches_cpu(&g, v);
    }
}

fn forward_matches_cpu(g: &emerald_wgpu::Gpu, variant: &str) {
    let mut r = rng(130);
    for c in cases() {
        let (ts, fl, flc) = inputs(g, &mut r, &c);
        let y = ops::rel_pos_attention(
            &ts[0].0,
            &ts[1].0,
            &ts[2].0,
            &ts[3].0,
            &ts[4].0,
            &ts[5].0,
            &fl,
            &cfg(&c),
        )
        .expect("attn");
        let key = rng::stream_key(4, 2);
        let (want, _) = cpu::rel_pos_attention(
            &ts[0].1,
            &ts[1].1,
            &ts[2].1,
            &ts[3].1,
            &ts[4].1,
            &ts[5].1,
            &flc,
            c.heads,
            c.ctx,
            c.shifted,
            c.drop as f64,
            key,
        );
        let what = format!(
            "{variant}: B{} T{} Th{} H{} D{} C{} shifted={} drop={}",
            c.b, c.t, c.th, c.heads, c.d, c.ctx, c.shifted, c.drop
        );
        assert_close(&what, &read(&y), &want, 1e-5, 1e-4);
    }
}

/// Rows of a (B, S, …) host array rotated so that logical row j lands at (j + ring) mod S.
fn ring_rows(data: &[f32], b: usize, s: usize, row: usize, ring: usize) -> Vec<f32> {
    let mut out = vec![0f32; data.len()];
    for bi in 0..b {
        for j in 0..s {
            let to = (j + ring) % s;
            out[(bi * s + to) * row..(bi * s + to + 1) * row]
                .copy_from_slice(&data[(bi * s + j) * row..(bi * s + j + 1) * row]);
        }
    }
    out
}

#[test]
fn ring_cache_matches_cpu_on_the_logical_order_for_every_variant() {
    let Some(g) = gpu() else { return };
    let mut r = rng(133);
    for v in attention_variants() {
        g.force_kernels(&format!("attention={v}")).expect("force");
        for c in cases() {
            let (s, hd) = (c.th + c.t, c.heads * c.d);
            let (ts, _, flc) = inputs(&g, &mut r, &c);
            let host = |t: &CpuTensor| t.data.iter().map(|&x| x as f32).collect::<Vec<f32>>();
            let key = rng::stream_key(4, 2);
            let (want, _) = cpu::rel_pos_attention(
                &ts[0].1,
                &ts[1].1,
                &ts[2].1,
                &ts[3].1,
                &ts[4].1,
                &ts[5].1,
                &flc,
                c.heads,
                c.ctx,
                c.shifted,
                c.drop as f64,
                key,
            );
            for ring in [0, 1, s / 2, s - 1].into_iter().filter(|&r| r < s) {
                let rot = |t: &CpuTensor, row: usize, shape: &[usize]| {
                    g.upload("ring", shape, &ring_rows(&host(t), c.b, s, row, ring))
                        .expect("upload")
                };
                let k = rot(&ts[1].1, hd, &[c.b, s, hd]);
                let vv = rot(&ts[2].1, hd, &[c.b, s, hd]);
                let fl = rot(&flc, 1, &[c.b, s]);
                let y = g
                    .no_grad(|| {
                        ops::rel_pos_attention_ring(
                            &ts[0].0,
                            &k,
                            &vv,
                            &ts[3].0,
                            &ts[4].0,
                            &ts[5].0,
                            &fl,
                            &cfg(&c),
                            ring,
                        )
                    })
                    .expect("ring attention");
                let what = format!(
                    "{v} ring {ring}: B{} T{} Th{} H{} D{} C{} shifted={} drop={}",
                    c.b, c.t, c.th, c.heads, c.d, c.ctx, c.shifted, c.drop
                );
                assert_close(&what, &read(&y), &want, 1e-5, 1e-4);
            }
        }
    }
    // Refused: a ring offset past the keys, and a ring on the tape (it has no backward).
    let c = &cases()[1];
    let (ts, fl, _) = inputs(&g, &mut r, c);
    let s = c.th + c.t;
    let e = g
        .no_grad(|| {
            ops::rel_pos_attention_ring(
                &ts[0].0,
                &ts[1].0,
                &ts[2].0,
                &ts[3].0,
                &ts[4].0,
                &ts[5].0,
                &fl,
                &cfg(c),
                s,
            )
        })
        .expect_err("offset past the keys");
    assert!(e.to_string().contains("ring offset"), "{e}");
    let _tape = g.tape().expect("tape");
    let e = ops::rel_pos_attention_ring(
        &ts[0].0,
        &ts[1].0,
        &ts[2].0,
        &ts[3].0,
        &ts[4].0,
        &ts[5].0,
        &fl,
        &cfg(c),
        0,
    )
    .expect_err("on the tape");
    assert!(e.to_string().contains("no backward"), "{e}");
}

#[test]
fn gradients_match_cpu_and_finite_differences_for_every_variant() {
    let Some(g) = gpu() else { return };
    for v in attention_variants() {
        g.force_kernels(&format!("attention={v}")).expect("force");
        gradients_match_cpu_and_finite_differences(&g, v);
    }
}

fn gradients_match_cpu_and_finite_differences(g: &emerald_wgpu::Gpu, variant: &str) {
    let mut r = rng(131);
    let names = ["dq", "dk", "dv", "dpos", "du", "dvb"];
    for c in cases() {
        let (ts, fl, flc) = inputs(g, &mut r, &c);
        let tape = g.tape().expect("tape");
        let y = ops::rel_pos_attention(
            &ts[0].0,
            &ts[1].0,
            &ts[2].0,
            &ts[3].0,
            &ts[4].0,
            &ts[5].0,
            &fl,
            &cfg(&c),
        )
        .expect("attn");
        let w = cpu_rand(&mut r, y.shape(), -1.0, 1.0);
        let wt = g.upload("w", &w.shape, &w.to_f32()).expect("w");
        tape.backward(&ops::sum_all(&y.mul(&wt).expect("m")).expect("s"))
            .expect("backward");
        let key = rng::stream_key(4, 2);
        let cpu_in: Vec<&CpuTensor> = ts.iter().map(|t| &t.1).collect();
        let want = cpu::rel_pos_attention_backward(
            cpu_in[0],
            cpu_in[1],
            cpu_in[2],
            cpu_in[3],
            cpu_in[4],
            cpu_in[5],
            &flc,
            c.heads,
            c.ctx,
            c.shifted,
            c.drop as f64,
            key,
            &w,
        );
        let what = format!(
            "{variant}: B{} T{} Th{} H{} D{} C{} shifted={} drop={}",
            c.b, c.t, c.th, c.heads, c.d, c.ctx, c.shifted, c.drop
        );
        let n = c.b * c.t;
        for (idx, name) in names.iter().enumerate() {
            let got = read(&ts[idx].0.grad().expect("gradient"));
            assert_close(
                &format!("{name} {what}"),
                &got,
                &want[idx],
                1e-5 * (1.0 + n as f64 / 64.0),
                1e-4,
            );
        }
        if c.b * (c.th + c.t) * c.heads * c.d <= 60 {
            for idx in 0..6 {
                check_fd(
                    &format!("{} {what}", names[idx]),
                    cpu_in[idx],
                    &want[idx],
                    |x| {
                        let mut args: Vec<&CpuTensor> = cpu_in.clone();
                        args[idx] = x;
                        let (y, _) = cpu::rel_pos_attention(
                            args[0],
                            args[1],
                            args[2],
                            args[3],
                            args[4],
                            args[5],
                            &flc,
                            c.heads,
                            c.ctx,
                            c.shifted,
                            c.drop as f64,
                            key,
                        );
                        dot(&y, &w)
                    },
                );
            }
        }
    }
}

#[test]
fn training_segment_at_model_size_matches_cpu() {
    let Some(g) = gpu() else { return };
    let mut r = rng(132);
    // B 16 × T 64 queries over a 64-step memory, 8 heads of 64, context 64.
    let c = Case {
        b: 16,
        t: 64,
        th: 64,
        heads: 8,
        d: 64,
        ctx: 64,
        shifted: false,
        drop: 0.0,
    };
    let (ts, fl, flc) = inputs(&g, &mut r, &c);
    let y = ops::rel_pos_attention(
        &ts[0].0,
        &ts[1].0,
        &ts[2].0,
        &ts[3].0,
        &ts[4].0,
        &ts[5].0,
        &fl,
        &cfg(&c),
    )
    .expect("attn");
    let (want, _) = cpu::rel_pos_attention(
        &ts[0].1,
        &ts[1].1,
        &ts[2].1,
        &ts[3].1,
        &ts[4].1,
        &ts[5].1,
        &flc,
        8,
        64,
        false,
        0.0,
        rng::stream_key(4, 2),
    );
    assert_close("model-size attention", &read(&y), &want, 2e-5, 1e-4);
}

#[test]
fn bad_shapes_and_settings_are_refused() {
    let Some(g) = gpu() else { return };
    let z = |s: &[usize]| g.zeros(s).expect("z");
    let (q, k, pos, u, fl) = (
        z(&[1, 2, 8]),
        z(&[1, 3, 8]),
        z(&[3, 8]),
        z(&[8]),
        z(&[1, 3]),
    );
    let c = RelAttention {
        heads: 3,
        context: 4,
        shifted: false,
        dropout: 0.0,
        seed: 0,
        stream: 0,
    };
    assert!(
        ops::rel_pos_attention(&q, &k, &k, &pos, &u, &u, &fl, &c).is_err(),
        "8 is not divisible by 3 heads"
    );
    let c = RelAttention {
        heads: 2,
        context: 300,
        ..c
    };
    assert!(
        ops::rel_pos_attention(&q, &k, &k, &pos, &u, &u, &fl, &c).is_err(),
        "context above 255"
    );
    let c = RelAttention { context: 4, ..c };
    let bad_pos = z(&[2, 8]);
    let e = ops::rel_pos_attention(&q, &k, &k, &bad_pos, &u, &u, &fl, &c).expect_err("pos rows");
    assert!(e.to_string().contains("pos must be (S, H·D)"), "{e}");
}

#[test]
fn cache_append_keeps_the_last_entries_detached() {
    let Some(g) = gpu() else { return };
    let mut r = rng(133);
    let (b, hd, ctx) = (2, 8, 4);
    let mut cache: Option<Tensor> = None;
    let mut all = Vec::new();
    for step in 0..7 {
        let (kv, kvc) = pair(&g, &mut r, &[b, 1, hd], -1.0, 1.0);
        all.push(kvc);
        let c = ops::kv_cache_append(cache.as_ref(), &kv, ctx).expect("append");
        let n = (step + 1).min(ctx);
        assert_eq!(c.shape(), [b, n, hd]);
        // The cache holds the last n entries in order.
        let got = read(&c);
        for bi in 0..b {
            for (slot, src) in all[all.len() - n..].iter().enumerate() {
                for e in 0..hd {
                    assert_eq!(got[(bi * n + slot) * hd + e], src.data[bi * hd + e] as f32);
                }
            }
        }
        assert!(!c.requires_grad(), "the cache is stored detached");
        cache = Some(c);
    }
}
