//! The fused MaskGIT pass (`shaders/maskgit_predict.wgsl`, `ops::maskgit_predict`) against
//! its CPU reference (the references of its parts, in f64) on awkward shapes, bit for bit
//! against the op chain it replaces, and where it declines. Tolerance against the CPU:
//! 1e-4 absolute + 1e-4 relative — two layer norms a block renormalise f32 rounding
//! (~1e-7 relative per op) of some 30 chained ops to unit scale; the attention's is 1e-5 +
//! 1e-4 alone (heads.rs). Off the tape only: it has no backward (on the tape the chain runs,
//! and its gradients are checked op by op), so there is no finite-difference check here.

mod common;
use common::*;
use emerald_wgpu::Tensor;
use emerald_wgpu::cpu::{self, CpuPassBlock, CpuTensor};
use emerald_wgpu::engine::ops::{self, PassBlock, PassWeights};
use rand::Rng;
use rand::rngs::StdRng;

/// (N, positions, groups, classes, width, heads, FFN, outputs, blocks).
type Case = (
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
);

/// Every parameter of a case in one buffer (as a model's parameter group holds them),
/// their CPU copies, and the shapes, in `PassBlock`'s order then the output layer.
struct Weights {
    all: Tensor,
    cpu: Vec<CpuTensor>,
    shapes: Vec<Vec<usize>>,
}

fn weights(g: &emerald_wgpu::Gpu, r: &mut StdRng, c: Case) -> Weights {
    let (_, _, _, _, w, _, f, o, nb) = c;
    let mut shapes = Vec::new();
    for _ in 0..nb {
        for s in [
            vec![w, w],
            vec![w],
            vec![w, w],
            vec![w],
            vec![w, w],
            vec![w],
            vec![w, w],
            vec![w],
            vec![w],
            vec![w],
            vec![w, f],
            vec![f],
            vec![f, w],
            vec![w],
            vec![w],
            vec![w],
        ] {
            shapes.push(s);
        }
    }
    shapes.extend([vec![w, o], vec![o]]);
    let cpu: Vec<CpuTensor> = shapes
        .iter()
        .map(|s| {
            let n: usize = s.iter().product();
            // Weights scaled as an initialiser would (about 1/√fan-in), so the sums stay O(1).
            let a = 1.0 / (s[0] as f32).sqrt();
            CpuTensor::from_f32(s, &rand_vec(r, n, -a, a))
        })
        .collect();
    let flat: Vec<f32> = cpu.iter().flat_map(|t| t.to_f32()).collect();
    let all = g.upload("weights", &[flat.len()], &flat).expect("weights");
    Weights { all, cpu, shapes }
}

/// Views of `w.all`, one per parameter.
fn views(w: &Weights) -> Vec<Tensor> {
    let mut off = 0;
    w.shapes
        .iter()
        .map(|s| {
            let n: usize = s.iter().product();
            let t = ops::slice(&w.all, 0, off, n)
                .and_then(|t| t.reshape(s))
                .expect("view");
            off += n;
            t
        })
        .collect()
}

fn pass<'a>(v: &'a [Tensor], heads: usize) -> PassWeights<'a> {
    let nb = (v.len() - 2) / 16;
    let blocks = (0..nb)
        .map(|b| {
            let t = |i: usize| (&v[16 * b + 2 * i], &v[16 * b + 2 * i + 1]);
            PassBlock {
                q: t(0),
                k: t(1),
                v: t(2),
                o: t(3),
                norm1: t(4),
                ffn1: t(5),
                ffn2: t(6),
                norm2: t(7),
            }
        })
        .collect();
    PassWeights {
        blocks,
        out: (&v[v.len() - 2], &v[v.len() - 1]),
        heads,
        eps: 1e-6,
    }
}

fn cpu_pass(w: &Weights) -> (Vec<CpuPassBlock>, cpu::CpuPair) {
    let c = &w.cpu;
    let nb = (c.len() - 2) / 16;
    let blocks = (0..nb)
        .map(|b| {
            let t = |i: usize| (c[16 * b + 2 * i].clone(), c[16 * b + 2 * i + 1].clone());
            CpuPassBlock {
                q: t(0),
                k: t(1),
                v: t(2),
                o: t(3),
                norm1: t(4),
                ffn1: t(5),
                ffn2: t(6),
                norm2: t(7),
            }
        })
        .collect();
    (blocks, (c[c.len() - 2].clone(), c[c.len() - 1].clone()))
}

/// Tables (G, K + 1, W), tokens (N, P, G) of classes and MASK = K, base (N, P, W).
fn inputs(g: &emerald_wgpu::Gpu, r: &mut StdRng, c: Case) -> [(Tensor, CpuTensor); 3] {
    let (n, p, groups, k, w, ..) = c;
    let toks: Vec<f32> = (0..n * p * groups)
        .map(|_| r.random_range(0..=k) as f32)
        .collect();
    let tc = CpuTensor::from_f32(&[n, p, groups], &toks);
    let tokens = (
        g.upload("tokens", &[n, p, groups], &toks).expect("tokens"),
        tc,
    );
    [
        pair(g, r, &[groups, k + 1, w], -1.0, 1.0),
        tokens,
        pair(g, r, &[n, p, w], -1.0, 1.0),
    ]
}

/// `mha=fused` forced (the kernel runs only with it), or `None` with the reason printed
/// where this adapter cannot run it (a failure under `CI=true`, whose lavapipe can).
fn fused_gpu() -> Option<emerald_wgpu::Gpu> {
    let g = gpu()?;
    match g.force_kernels("mha=fused") {
        Ok(()) => Some(g),
        Err(e) => {
            assert!(
                std::env::var("CI").map_or(true, |v| v != "true"),
                "CI=true: {e}"
            );
            eprintln!("SKIPPED: the fused MaskGIT pass needs mha=fused here: {e}");
            None
        }
    }
}

#[test]
fn the_fused_pass_matches_the_cpu_reference_on_awkward_shapes() {
    let Some(g) = fused_gpu() else { return };
    let mut r = rng(431);
    let cases: [Case; 6] = [
        (1, 1, 1, 1, 1, 1, 1, 1, 1),
        (3, 3, 2, 3, 4, 2, 3, 5, 1),
        // The `learn` preset's predictor.
        (17, 16, 4, 4, 8, 2, 16, 16, 1),
        (5, 17, 3, 5, 12, 3, 32, 17, 2),
        (257, 9, 1, 2, 16, 4, 7, 32, 2),
        // Large: 64 imagination starts' worth × 33, every limit at once.
        (2112, 32, 4, 8, 16, 2, 32, 32, 2),
    ];
    for c in cases {
        let w = weights(&g, &mut r, c);
        let v = views(&w);
        let [(tables, tc), (tokens, kc), (base, bc)] = inputs(&g, &mut r, c);
        let got = ops::maskgit_predict(&tables, &tokens, &base, &pass(&v, c.5))
            .expect("fused pass")
            .unwrap_or_else(|| panic!("{c:?}: the fused pass declined"));
        assert_eq!(got.shape(), [c.0, c.1, c.7]);
        let (blocks, out) = cpu_pass(&w);
        let want = cpu::maskgit_predict(&tc, &kc, &bc, &blocks, &out, c.5, 1e-6);
        assert_close(
            &format!("maskgit_predict {c:?}"),
            &read(&got),
            &want,
            1e-4,
            1e-4,
        );
    }
}

/// On the CPU adapters' kernels (the rule's shuffle matmuls and `mha_fused`), the fused
/// pass is the chain `MaskGit::predict_from` runs, bit for bit, so a `learn` run's metrics
/// do not move with it. Elsewhere the chain's kernels sum in other orders: checked to the
/// tolerance only.
#[test]
fn the_fused_pass_is_the_op_chain_bit_for_bit() {
    let Some(g) = fused_gpu() else { return };
    let mut r = rng(432);
    let cpu_adapter = g.adapter_info().device_type == wgpu::DeviceType::Cpu;
    for c in [
        (64, 16, 4, 4, 8, 2, 16, 16, 1),
        (7, 16, 4, 4, 8, 2, 16, 16, 2),
        (3, 4, 4, 4, 8, 2, 16, 16, 1),
    ] {
        let w = weights(&g, &mut r, c);
        let v = views(&w);
        let pw = pass(&v, c.5);
        let [(tables, _), (tokens, _), (base, _)] = inputs(&g, &mut r, c);
        let fused = read(
            &ops::maskgit_predict(&tables, &tokens, &base, &pw)
                .expect("fused")
                .expect("applies"),
        );
        let mut x = ops::embedding_sum(&tables, &tokens, &base).expect("input");
        for b in &pw.blocks {
            let q = ops::linear(&x, b.q.0, Some(b.q.1)).expect("q");
            let k = ops::linear(&x, b.k.0, Some(b.k.1)).expect("k");
            let vv = ops::linear(&x, b.v.0, Some(b.v.1)).expect("v");
            let a = ops::multi_head_attention(&q, &k, &vv, c.5, 0.0, 0, 0).expect("mha");
            let a = ops::linear(&a, b.o.0, Some(b.o.1)).expect("o");
            x = ops::add_layer_norm(&x, &a, b.norm1.0, b.norm1.1, 1e-6).expect("n1");
            let h = ops::linear_relu(&x, b.ffn1.0, b.ffn1.1).expect("ffn1");
            let f = ops::linear(&h, b.ffn2.0, Some(b.ffn2.1)).expect("ffn2");
            x = ops::add_layer_norm(&x, &f, b.norm2.0, b.norm2.1, 1e-6).expect("n2");
        }
        let chain = read(&ops::linear(&x, pw.out.0, Some(pw.out.1)).expect("out"));
        if cpu_adapter {
            let first = fused
                .iter()
                .zip(&chain)
                .position(|(a, b)| a.to_bits() != b.to_bits());
            assert!(
                first.is_none(),
                "{c:?}: not bit for bit, first at {first:?}: {:?} against {:?}",
                first.map(|i| fused[i]),
                first.map(|i| chain[i])
            );
        } else {
            let want = CpuTensor::from_f32(&[chain.len()], &chain);
            assert_close(
                &format!("{c:?} against the chain"),
                &fused,
                &want,
                1e-4,
                1e-4,
            );
        }
    }
}

#[test]
fn the_fused_pass_declines_what_it_cannot_hold_and_names_bad_shapes() {
    let Some(g) = fused_gpu() else { return };
    let mut r = rng(433);
    let fits: Case = (2, 16, 4, 4, 8, 2, 16, 16, 1);
    // Too wide (17), too many positions (33), three blocks.
    for c in [
        (2, 16, 4, 4, 17, 1, 16, 16, 1),
        (2, 33, 4, 4, 8, 2, 16, 16, 1),
        (2, 16, 4, 4, 8, 2, 16, 16, 3),
    ] {
        let w = weights(&g, &mut r, c);
        let v = views(&w);
        let [(tables, _), (tokens, _), (base, _)] = inputs(&g, &mut r, c);
        let got = ops::maskgit_predict(&tables, &tokens, &base, &pass(&v, c.5)).expect("ok");
        assert!(got.is_none(), "{c:?}: should decline");
    }
    // Parameters in several buffers.
    let w = weights(&g, &mut r, fits);
    let apart: Vec<Tensor> = w
        .cpu
        .iter()
        .map(|t| g.upload("w", &t.shape, &t.to_f32()).expect("w"))
        .collect();
    let [(tables, _), (tokens, _), (base, _)] = inputs(&g, &mut r, fits);
    assert!(
        ops::maskgit_predict(&tables, &tokens, &base, &pass(&apart, 2))
            .expect("ok")
            .is_none()
    );
    // On a tape that wants the base's gradient.
    let v = views(&w);
    let bp = g
        .param("base", base.shape(), &read(&base))
        .expect("base param");
    let _tape = g.tape().expect("tape");
    assert!(
        ops::maskgit_predict(&tables, &tokens, &bp, &pass(&v, 2))
            .expect("ok")
            .is_none()
    );
    drop(_tape);
    // `mha=matmul`: the chain.
    g.force_kernels("mha=matmul").expect("force");
    assert!(
        ops::maskgit_predict(&tables, &tokens, &base, &pass(&v, 2))
            .expect("ok")
            .is_none()
    );
    g.force_kernels("mha=fused").expect("force");
    // A base whose width is not the tables'.
    let (bad, _) = pair(&g, &mut r, &[2, 16, 4], -1.0, 1.0);
    let e = ops::maskgit_predict(&tables, &tokens, &bad, &pass(&v, 2)).expect_err("a shape error");
    assert!(e.to_string().contains("(N, P, W)"), "{e}");
}
