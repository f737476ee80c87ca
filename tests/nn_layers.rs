//! nn layers: initialisation statistics and determinism, the registry's names, and each
//! layer's output against the CPU reference ops it composes; gradients reach every parameter.

use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops::{self, BinaryOp, UnaryOp};
use emerald_wgpu::nn::init::init_values;
use emerald_wgpu::nn::{
    Dropout, Init, LayerNorm, Linear, Mlp, ParamBuilder, RelTransformerBlock, ResBlock,
};
use emerald_wgpu::{Gpu, Tensor};

fn gpu() -> Option<Gpu> {
    match Gpu::from_arg(None) {
        Ok(g) => Some(g),
        Err(e) if std::env::var("CI").is_ok_and(|v| v == "true") => panic!("CI=true: {e}"),
        Err(e) => {
            eprintln!("SKIPPED: no GPU adapter ({e})");
            None
        }
    }
}

fn read(t: &Tensor) -> Vec<f32> {
    t.to_vec().expect("readback")
}

fn close(what: &str, got: &[f32], want: &CpuTensor, tol: f64) {
    for (i, (&g, &w)) in got.iter().zip(&want.data).enumerate() {
        assert!(
            (g as f64 - w).abs() <= tol * (1.0 + w.abs()),
            "{what}[{i}]: {g} vs {w}"
        );
    }
}

#[test]
fn initialisations_have_the_specified_statistics_and_are_deterministic() {
    let n = 200_000;
    let (fi, fo) = (512, 512);
    let v = init_values(
        Init::DreamerNormal {
            fan_in: fi,
            fan_out: fo,
        },
        n,
        1,
        "w",
    );
    let std_target = (2.0 / (fi + fo) as f64).sqrt();
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
    let std = (v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    // 1.1368467 undoes the std lost by truncating a unit normal at ±2σ (0.8796).
    assert!(
        mean.abs() < 3.0 * std_target / (n as f64).sqrt() * 2.0,
        "mean {mean}"
    );
    assert!(
        (std / std_target - 1.0).abs() < 0.01,
        "std {std} vs {std_target}"
    );
    let cut = 2.0 * 1.136_846_7 * std_target;
    assert!(v.iter().all(|&x| (x as f64).abs() <= cut + 1e-7));
    let x = init_values(
        Init::XavierUniform {
            fan_in: 17,
            fan_out: 255,
        },
        n,
        1,
        "x",
    );
    let a = (6.0f64 / 272.0).sqrt();
    assert!(x.iter().all(|&v| (v as f64).abs() <= a));
    assert_eq!(
        v,
        init_values(
            Init::DreamerNormal {
                fan_in: fi,
                fan_out: fo
            },
            n,
            1,
            "w"
        ),
        "same seed and name"
    );
    assert_ne!(
        v[..100],
        init_values(
            Init::DreamerNormal {
                fan_in: fi,
                fan_out: fo
            },
            100,
            1,
            "w2"
        )[..],
        "names differ"
    );
    assert_ne!(
        v[..100],
        init_values(
            Init::DreamerNormal {
                fan_in: fi,
                fan_out: fo
            },
            100,
            2,
            "w"
        )[..],
        "seeds differ"
    );
}

#[test]
fn registry_names_are_dotted_and_unique() {
    let mut pb = ParamBuilder::new(0);
    let _a = Linear::new(&mut pb, "enc.proj", 3, 4, true, Init::Zeros);
    let names: Vec<String> = pb.listing().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, ["enc.proj.weight", "enc.proj.bias"]);
    assert_eq!(pb.numel(), 16);
    let _b = Linear::new(&mut pb, "enc.proj", 3, 4, true, Init::Zeros);
    if let Some(g) = gpu() {
        let e = pb.finish(&g, "wm").err().expect("duplicate names");
        assert!(e.to_string().contains("declared twice"), "{e}");
    }
}

#[test]
fn layers_match_the_cpu_ops_they_compose_and_train_every_parameter() {
    let Some(g) = gpu() else { return };
    let mut pb = ParamBuilder::new(7);
    let lin = Linear::new(
        &mut pb,
        "lin",
        6,
        5,
        true,
        Init::XavierUniform {
            fan_in: 6,
            fan_out: 5,
        },
    );
    let ln = LayerNorm::new(&mut pb, "ln", 5, 1e-3);
    let mlp = Mlp::new(&mut pb, "mlp", 5, 8, 2, 1e-3);
    let res = ResBlock::new(&mut pb, "res", 4);
    let blk = RelTransformerBlock::new(&mut pb, "tf", 8, 2, 16, 3);
    let p = pb.finish(&g, "test").expect("params");
    let cpu_of = |name: &str| {
        let t = p.get(name).expect("param");
        CpuTensor::from_f32(t.shape(), &read(t))
    };
    let xv: Vec<f32> = (0..3 * 6)
        .map(|i| ((i * 37 % 11) as f32 - 5.0) / 5.0)
        .collect();
    let x = g.upload("x", &[3, 6], &xv).expect("x");
    let xc = CpuTensor::from_f32(&[3, 6], &xv);
    // Linear and LayerNorm against the CPU ops.
    let y = lin.forward(&p, &x).expect("linear");
    let want = cpu::binary(
        &cpu::matmul(&xc, &cpu_of("lin.weight"), false, false),
        &cpu_of("lin.bias"),
        BinaryOp::Add,
    );
    close("linear", &read(&y), &want, 1e-5);
    let z = ln.forward(&p, &y).expect("ln");
    close(
        "layer norm",
        &read(&z),
        &cpu::layer_norm(&want, &cpu_of("ln.weight"), &cpu_of("ln.bias"), 1e-3),
        1e-4,
    );
    // MLP: 2 × [Linear(no bias) → LN → SiLU].
    let m = mlp.forward(&p, &z).expect("mlp");
    let mut h = cpu::layer_norm(&want, &cpu_of("ln.weight"), &cpu_of("ln.bias"), 1e-3);
    for i in 0..2 {
        h = cpu::matmul(&h, &cpu_of(&format!("mlp.{i}.linear.weight")), false, false);
        h = cpu::layer_norm(
            &h,
            &cpu_of(&format!("mlp.{i}.norm.weight")),
            &cpu_of(&format!("mlp.{i}.norm.bias")),
            1e-3,
        );
        h = cpu::unary(&h, UnaryOp::Silu);
    }
    close("mlp", &read(&m), &h, 1e-4);
    // Residual block: shape kept, equal to the CPU composition.
    let img: Vec<f32> = (0..2 * 5 * 5 * 4)
        .map(|i| ((i * 13 % 7) as f32 - 3.0) / 3.0)
        .collect();
    let xi = g.upload("img", &[2, 5, 5, 4], &img).expect("img");
    let ic = CpuTensor::from_f32(&[2, 5, 5, 4], &img);
    let r = res.forward(&p, &xi).expect("res");
    let silu_ln = |t: &CpuTensor, n: &str| {
        cpu::unary(
            &cpu::layer_norm(
                t,
                &cpu_of(&format!("{n}.weight")),
                &cpu_of(&format!("{n}.bias")),
                1e-3,
            ),
            UnaryOp::Silu,
        )
    };
    let h1 = cpu::conv2d(
        &silu_ln(&ic, "res.norm1"),
        &cpu_of("res.conv1.weight"),
        None,
        3,
        1,
        [1; 4],
    );
    let h2 = cpu::conv2d(
        &silu_ln(&h1, "res.norm2"),
        &cpu_of("res.conv2.weight"),
        None,
        3,
        1,
        [1; 4],
    );
    close(
        "resblock",
        &read(&r),
        &cpu::binary(&ic, &h2, BinaryOp::Add),
        1e-4,
    );
    // Transformer block over a memory: output shape, and a gradient for every parameter.
    let (b, t, th) = (2, 3, 2);
    let xt: Vec<f32> = (0..b * t * 8)
        .map(|i| ((i * 29 % 13) as f32 - 6.0) / 6.0)
        .collect();
    let xs = g.upload("xs", &[b, t, 8], &xt).expect("xs");
    let mem: Vec<f32> = (0..b * th * 8)
        .map(|i| ((i * 7 % 5) as f32 - 2.0) / 2.0)
        .collect();
    let mk = g.upload("memk", &[b, th, 8], &mem).expect("mk");
    let table = g
        .upload("table", &[th + t, 8], &ops::sinusoid_table(th + t, 8))
        .expect("table");
    let flags = g.zeros(&[b, th + t]).expect("flags");
    let tape = g.tape().expect("tape");
    let own = blk.kv(&p, &xs).expect("kv");
    let kv = emerald_wgpu::nn::BlockKv {
        k: ops::concat(&[&mk, &own.k], 1).expect("k"),
        v: ops::concat(&[&mk, &own.v], 1).expect("v"),
    };
    let drop = Dropout {
        p: 0.1,
        seed: 3,
        stream: 4,
    };
    let out = blk
        .forward(&p, &xs, &kv, &table, &flags, false, drop)
        .expect("block");
    assert_eq!(out.shape(), [b, t, 8]);
    let loss = ops::sum_all(&out.mul(&out.sin_like()).expect("m")).expect("loss");
    tape.backward(&loss).expect("backward");
    for (name, _) in p.group.params().iter().map(|t| (t.name().to_string(), ())) {
        if !name.starts_with("tf.") {
            continue;
        }
        let gsum: f32 = read(&p.get(&name).expect("p").grad().expect("grad"))
            .iter()
            .map(|v| v.abs())
            .sum();
        // u is zero-init but its gradient is not (it multiplies the keys).
        assert!(gsum > 0.0, "{name} received no gradient");
    }
}

trait SinLike {
    fn sin_like(&self) -> Tensor;
}
impl SinLike for Tensor {
    /// A fixed, non-constant weighting for the test loss (detached).
    fn sin_like(&self) -> Tensor {
        self.detach()
            .tanh()
            .expect("tanh")
            .add_scalar(0.5)
            .expect("add")
    }
}
