//! The fused narrow MLP (`shaders/fused_mlp.wgsl`, `ops::fused_mlp`) against its CPU
//! reference (plain f64 loops) on awkward shapes, bit for bit against the op chain it
//! replaces, and where it declines. Tolerance against the CPU: 1e-4 absolute + 1e-4
//! relative — each layer norm renormalises the f32 rounding (~1e-7 relative per op) of
//! up to ~260-term sums to unit scale, and SiLU and the next product carry it on; measured
//! errors are ~1e-6. Off the tape only: it has no backward (on the tape the chain runs, and
//! its gradients are checked op by op), so there is no finite-difference check here.

mod common;
use common::*;
use emerald_wgpu::Tensor;
use emerald_wgpu::cpu::{self, CpuLatent, CpuMlpLayer, CpuMlpPart, CpuTensor};
use emerald_wgpu::engine::ops::{self, MlpLayer, MlpPart, Projection};
use rand::rngs::StdRng;

/// A part: a latent projection (positions P, channels C → Q, width E) or a row of E.
#[derive(Clone, Copy, Debug)]
enum PartSpec {
    Latent(usize, usize, usize, usize),
    Row(usize),
}

/// A layer: (outputs, bias, layer norm, SiLU).
type LayerSpec = (usize, bool, bool, bool);

#[derive(Clone, Debug)]
struct Case {
    n: usize,
    parts: Vec<PartSpec>,
    layers: Vec<LayerSpec>,
}

const EPS: f32 = 1e-3;

/// Every parameter of a case in one buffer (as a model's parameter group holds them), as
/// views, with their CPU copies; the inputs apart. In order: per latent part conv w, conv
/// b, γ, β, linear w, linear b; per layer w, (b), (γ, β).
struct Built {
    views: Vec<Tensor>,
    cpu: Vec<CpuTensor>,
    data: Vec<(Tensor, CpuTensor)>,
}

fn build(g: &emerald_wgpu::Gpu, r: &mut StdRng, c: &Case) -> Built {
    let mut shapes: Vec<Vec<usize>> = Vec::new();
    let mut data = Vec::new();
    let mut width = 0;
    for p in &c.parts {
        match *p {
            PartSpec::Latent(pos, ch, q, e) => {
                shapes.extend([
                    vec![1, 1, ch, q],
                    vec![q],
                    vec![q],
                    vec![q],
                    vec![pos * q, e],
                    vec![e],
                ]);
                // One-hot-like latents: 0/1 values, as imagination feeds the projection.
                let z: Vec<f32> = rand_vec(r, c.n * pos * ch, 0.0, 1.0)
                    .into_iter()
                    .map(|v| if v < 0.3 { 1.0 } else { 0.0 })
                    .collect();
                let t = g.upload("z", &[c.n, pos, ch], &z).expect("z");
                data.push((t, CpuTensor::from_f32(&[c.n, pos, ch], &z)));
                width += e;
            }
            PartSpec::Row(e) => {
                data.push(pair(g, r, &[c.n, e], -1.0, 1.0));
                width += e;
            }
        }
    }
    for &(o, bias, ln, _) in &c.layers {
        shapes.push(vec![width, o]);
        if bias {
            shapes.push(vec![o]);
        }
        if ln {
            shapes.extend([vec![o], vec![o]]);
        }
        width = o;
    }
    let cpu: Vec<CpuTensor> = shapes
        .iter()
        .map(|s| {
            let n: usize = s.iter().product();
            // Weights about 1/√fan-in (an initialiser's scale), so the sums stay O(1);
            // γ around 1.
            let fan = if s.len() > 1 { s[s.len() - 2] } else { 1 };
            let a = 1.0 / (fan as f32).sqrt();
            CpuTensor::from_f32(s, &rand_vec(r, n, -a, a))
        })
        .collect();
    let flat: Vec<f32> = cpu.iter().flat_map(|t| t.to_f32()).collect();
    let all = g.upload("weights", &[flat.len()], &flat).expect("weights");
    let mut off = 0;
    let views = shapes
        .iter()
        .map(|s| {
            let n: usize = s.iter().product();
            let t = ops::slice(&all, 0, off, n)
                .and_then(|t| t.reshape(s))
                .expect("view");
            off += n;
            t
        })
        .collect();
    Built { views, cpu, data }
}

/// The op's arguments over `params` (views or tensors apart) and `data`.
fn program<'a>(
    c: &Case,
    params: &'a [Tensor],
    data: &'a [(Tensor, CpuTensor)],
) -> (Vec<MlpPart<'a>>, Vec<MlpLayer<'a>>) {
    let mut i = 0;
    let mut parts = Vec::new();
    for (p, (d, _)) in c.parts.iter().zip(data) {
        match p {
            PartSpec::Latent(..) => {
                let v = &params[i..i + 6];
                parts.push(MlpPart::Latent(
                    d,
                    Projection {
                        conv: (&v[0], &v[1]),
                        norm: (&v[2], &v[3]),
                        eps: EPS,
                        linear: (&v[4], &v[5]),
                    },
                ));
                i += 6;
            }
            PartSpec::Row(_) => parts.push(MlpPart::Row(d)),
        }
    }
    let mut layers = Vec::new();
    for &(_, bias, ln, silu) in &c.layers {
        let weight = &params[i];
        i += 1;
        let bias = bias.then(|| {
            i += 1;
            &params[i - 1]
        });
        let norm = ln.then(|| {
            i += 2;
            ((&params[i - 2], &params[i - 1]), EPS)
        });
        layers.push(MlpLayer {
            weight,
            bias,
            norm,
            silu,
        });
    }
    (parts, layers)
}

fn reference(c: &Case, b: &Built) -> CpuTensor {
    let w = &b.cpu;
    let mut i = 0;
    let mut parts = Vec::new();
    for (p, (_, d)) in c.parts.iter().zip(&b.data) {
        match p {
            PartSpec::Latent(..) => {
                parts.push(CpuMlpPart::Latent(Box::new(CpuLatent {
                    z: d.clone(),
                    conv: (w[i].clone(), w[i + 1].clone()),
                    norm: (w[i + 2].clone(), w[i + 3].clone()),
                    eps: EPS as f64,
                    linear: (w[i + 4].clone(), w[i + 5].clone()),
                })));
                i += 6;
            }
            PartSpec::Row(_) => parts.push(CpuMlpPart::Row(d.clone())),
        }
    }
    let mut layers = Vec::new();
    for &(_, bias, ln, silu) in &c.layers {
        let weight = w[i].clone();
        i += 1;
        let bias = bias.then(|| {
            i += 1;
            w[i - 1].clone()
        });
        let norm = ln.then(|| {
            i += 2;
            ((w[i - 2].clone(), w[i - 1].clone()), EPS as f64)
        });
        layers.push(CpuMlpLayer {
            weight,
            bias,
            norm,
            silu,
        });
    }
    cpu::fused_mlp(&parts, &layers)
}

/// Every product on `shuffle` (where the kernel runs), or `None` with the reason printed
/// where this adapter cannot run it (a failure under `CI=true`, whose lavapipe can).
fn shuffle_gpu() -> Option<emerald_wgpu::Gpu> {
    let g = gpu()?;
    match g.force_kernels("matmul=shuffle") {
        Ok(()) => Some(g),
        Err(e) => {
            assert!(
                std::env::var("CI").map_or(true, |v| v != "true"),
                "CI=true: {e}"
            );
            eprintln!("SKIPPED: the fused MLP needs matmul=shuffle here: {e}");
            None
        }
    }
}

fn case(n: usize, parts: &[PartSpec], layers: &[LayerSpec]) -> Case {
    Case {
        n,
        parts: parts.to_vec(),
        layers: layers.to_vec(),
    }
}

use PartSpec::{Latent, Row};

/// The `learn` preset's actor (and critic, reward, continue) head: proj(z) ‖ h → Linear →
/// LN → SiLU → output layer; and its step input: proj(z) ‖ a → the action mixer.
fn learn_head(n: usize, outs: usize) -> Case {
    case(
        n,
        &[Latent(16, 16, 4, 32), Row(32)],
        &[(128, false, true, true), (outs, true, false, false)],
    )
}

fn learn_mixer(n: usize) -> Case {
    case(
        n,
        &[Latent(16, 16, 4, 32), Row(3)],
        &[(32, false, true, true), (32, false, true, false)],
    )
}

#[test]
fn the_fused_mlp_matches_the_cpu_reference_on_awkward_shapes() {
    let Some(g) = shuffle_gpu() else { return };
    let mut r = rng(441);
    let cases = [
        case(1, &[Row(1)], &[(1, false, false, false)]),
        case(3, &[Row(3)], &[(3, true, true, true)]),
        case(
            17,
            &[Latent(3, 5, 3, 17), Row(9)],
            &[(17, false, true, true), (5, true, false, false)],
        ),
        // A reward head reading the previous step: two projections and two rows.
        case(
            257,
            &[
                Latent(16, 16, 4, 32),
                Row(32),
                Latent(16, 16, 4, 32),
                Row(3),
            ],
            &[(128, false, true, true), (255, true, false, false)],
        ),
        // Every width limit: 256-wide input, hidden and output; P·Q = 256.
        case(
            9,
            &[Latent(32, 7, 8, 200), Row(56)],
            &[
                (256, true, true, true),
                (250, false, true, false),
                (256, true, false, false),
            ],
        ),
        learn_mixer(64),
        // Large: the heads over a `learn` trajectory's states, 9 × 64 starts × 4 chunks.
        learn_head(2304, 1),
    ];
    for c in cases {
        let b = build(&g, &mut r, &c);
        let (parts, layers) = program(&c, &b.views, &b.data);
        let got = ops::fused_mlp(&parts, &layers)
            .expect("fused mlp")
            .unwrap_or_else(|| panic!("{c:?}: the fused MLP declined"));
        let want = reference(&c, &b);
        assert_eq!(got.shape(), &want.shape[..], "{c:?}");
        assert_close(&format!("fused_mlp {c:?}"), &read(&got), &want, 1e-4, 1e-4);
    }
}

/// The op chain the fused MLP replaces, as the model runs it (`Head::forward`,
/// `ActionMixer::forward` over `LatentProjection::forward`).
fn chain(c: &Case, parts: &[MlpPart<'_>], layers: &[MlpLayer<'_>]) -> Vec<f32> {
    let mut xs = Vec::new();
    for p in parts {
        match p {
            MlpPart::Row(x) => xs.push((*x).clone()),
            MlpPart::Latent(z, pr) => {
                let s = z.shape();
                let zz = z.reshape(&[s[0], 1, s[1], s[2]]).expect("z as an image");
                let y = ops::conv2d(&zz, pr.conv.0, Some(pr.conv.1), ops::ConvSpec::new(1, 1, 0))
                    .expect("conv");
                let y = ops::layer_norm_silu(&y, pr.norm.0, pr.norm.1, pr.eps).expect("norm");
                let y = y.reshape(&[c.n, y.numel() / c.n]).expect("flat");
                xs.push(ops::linear(&y, pr.linear.0, Some(pr.linear.1)).expect("linear"));
            }
        }
    }
    let refs: Vec<&Tensor> = xs.iter().collect();
    let mut x = ops::concat(&refs, 1).expect("concat");
    for l in layers {
        x = ops::linear(&x, l.weight, l.bias).expect("layer");
        if let Some(((gm, bt), eps)) = l.norm {
            x = if l.silu {
                ops::layer_norm_silu(&x, gm, bt, eps)
            } else {
                ops::layer_norm(&x, gm, bt, eps)
            }
            .expect("layer norm");
        }
    }
    read(&x)
}

/// On the CPU adapters' kernels (the shuffle matmuls, the layer norm's), the fused MLP is
/// the chain the model runs, bit for bit, so a `learn` run's metrics do not move with it.
/// Elsewhere (no such adapter) checked to the tolerance only.
#[test]
fn the_fused_mlp_is_the_op_chain_bit_for_bit() {
    let Some(g) = shuffle_gpu() else { return };
    let mut r = rng(442);
    let cpu_adapter = g.adapter_info().device_type == wgpu::DeviceType::Cpu;
    for c in [
        learn_head(64, 3),
        learn_mixer(64),
        learn_head(576, 1),
        learn_head(7, 255),
    ] {
        let b = build(&g, &mut r, &c);
        let (parts, layers) = program(&c, &b.views, &b.data);
        let fused = read(
            &ops::fused_mlp(&parts, &layers)
                .expect("fused")
                .expect("applies"),
        );
        let want = chain(&c, &parts, &layers);
        if cpu_adapter {
            let first = fused
                .iter()
                .zip(&want)
                .position(|(a, b)| a.to_bits() != b.to_bits());
            assert!(
                first.is_none(),
                "{c:?}: not bit for bit, first at {first:?}: {:?} against {:?}",
                first.map(|i| fused[i]),
                first.map(|i| want[i])
            );
        } else {
            let w = CpuTensor::from_f32(&[want.len()], &want);
            assert_close(&format!("{c:?} against the chain"), &fused, &w, 1e-4, 1e-4);
        }
    }
}

#[test]
fn the_fused_mlp_declines_what_it_cannot_hold_and_names_bad_shapes() {
    let Some(g) = shuffle_gpu() else { return };
    let mut r = rng(443);
    // Too wide (257), P·Q past 256, five parts.
    for c in [
        case(2, &[Row(8)], &[(257, false, false, false)]),
        case(2, &[Latent(33, 4, 8, 8)], &[(8, false, false, false)]),
        case(
            2,
            &[Row(1), Row(1), Row(1), Row(1), Row(1)],
            &[(4, false, false, false)],
        ),
    ] {
        let b = build(&g, &mut r, &c);
        let (parts, layers) = program(&c, &b.views, &b.data);
        assert!(
            ops::fused_mlp(&parts, &layers).expect("ok").is_none(),
            "{c:?}: should decline"
        );
    }
    let c = learn_head(4, 3);
    let b = build(&g, &mut r, &c);
    // Parameters in several buffers.
    let apart: Vec<Tensor> = b
        .cpu
        .iter()
        .map(|t| g.upload("w", &t.shape, &t.to_f32()).expect("w"))
        .collect();
    let (parts, layers) = program(&c, &apart, &b.data);
    assert!(ops::fused_mlp(&parts, &layers).expect("ok").is_none());
    // Layer norms with different epsilons.
    let (parts, mut layers) = program(&c, &b.views, &b.data);
    layers[0].norm = layers[0].norm.map(|(gb, _)| (gb, 1e-5));
    assert!(ops::fused_mlp(&parts, &layers).expect("ok").is_none());
    // On a tape that wants a row's gradient.
    let h = &b.data[1].0;
    let hp = g.param("h", h.shape(), &read(h)).expect("h param");
    let data = vec![b.data[0].clone(), (hp, b.data[1].1.clone())];
    let (parts, layers) = program(&c, &b.views, &data);
    let tape = g.tape().expect("tape");
    assert!(ops::fused_mlp(&parts, &layers).expect("ok").is_none());
    drop(tape);
    // The products on `general`: the chain.
    g.force_kernels("matmul=general").expect("force");
    let (parts, layers) = program(&c, &b.views, &b.data);
    assert!(ops::fused_mlp(&parts, &layers).expect("ok").is_none());
    g.force_kernels("matmul=shuffle").expect("force");
    // A layer whose input width is not the concat's.
    let mut bad = c.clone();
    bad.parts[1] = Row(31);
    let bb = build(&g, &mut r, &bad);
    let (parts, _) = program(&bad, &bb.views, &bb.data);
    let (_, layers) = program(&c, &b.views, &b.data);
    let e = ops::fused_mlp(&parts, &layers).expect_err("a shape error");
    assert!(e.to_string().contains("after a width of 63"), "{e}");
}
