//! The `shuffle` and `packed` matmul variants side by side on the model's product shapes
//! (the small preset's, paper imagination's and the paper world-model step's, forward and
//! the two backward forms), best of 3 after one untimed run.
//!
//! `cargo run --release --example matmul_variants`. A diagnostic, not a test: the figures
//! are this machine's (BENCHMARKS.md, issue 25); they set the `matmul.big` class's bound.

use emerald_wgpu::Gpu;
use emerald_wgpu::engine::ops;
use std::time::Instant;

/// Best of three timed runs of `run` after an untimed one (pipelines, buffers).
fn best(g: &Gpu, mut run: impl FnMut() -> emerald_wgpu::Result<()>) -> emerald_wgpu::Result<f64> {
    run()?;
    g.finish()?;
    let mut best = f64::MAX;
    for _ in 0..3 {
        let t0 = Instant::now();
        run()?;
        g.finish()?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok(best)
}

fn main() -> emerald_wgpu::Result<()> {
    let g = Gpu::from_arg(None)?;
    // (label, M, K, N, A transposed, B transposed)
    let cases = [
        ("small: qkv 64×128·128×384", 64, 128, 384, false, false),
        ("small: ffn 64×128·128×256", 64, 128, 256, false, false),
        ("small: dW 128×64·64×384 (Aᵀ)", 128, 64, 384, true, false),
        ("small: MaskGIT 1024×64·64×192", 1024, 64, 192, false, false),
        ("imagine: qkv 64×512·512×1536", 64, 512, 1536, false, false),
        (
            "imagine: MaskGIT 1024×256·256×768",
            1024,
            256,
            768,
            false,
            false,
        ),
        ("step: qkv 1024×512·512×1536", 1024, 512, 1536, false, false),
        (
            "step: dX 1024×1536·(512×1536)ᵀ",
            1024,
            1536,
            512,
            false,
            true,
        ),
        (
            "step: dW 512×1024·1024×1536 (Aᵀ)",
            512,
            1024,
            1536,
            true,
            false,
        ),
        (
            "step: MaskGIT 16384×256·256×768",
            16384,
            256,
            768,
            false,
            false,
        ),
        (
            "step: MaskGIT dW 256×16384·16384×768 (Aᵀ)",
            256,
            16384,
            768,
            true,
            false,
        ),
        ("conv dx 65536×32·(288×32)ᵀ", 65536, 32, 288, false, true),
        ("conv dx 16384×64·(512×64)ᵀ", 16384, 64, 512, false, true),
        ("conv dx 16384×64·(576×64)ᵀ", 16384, 64, 576, false, true),
        ("convT 16384×64·64×512", 16384, 64, 512, false, false),
        ("convT 65536×32·32×48", 65536, 32, 48, false, false),
        ("N 128: 16384×1024·1024×128", 16384, 1024, 128, false, false),
        ("N 128: 4096×256·256×128", 4096, 256, 128, false, false),
        ("M 128: 128×512·512×512", 128, 512, 512, false, false),
        ("square 256³", 256, 256, 256, false, false),
        ("square 512³", 512, 512, 512, false, false),
        ("square 1024³", 1024, 1024, 1024, false, false),
    ];
    println!("on {}", g.adapter_info().name);
    for (label, m, k, n, ta, tb) in cases {
        let a_shape = if ta { [k, m] } else { [m, k] };
        let b_shape = if tb { [n, k] } else { [k, n] };
        let a = ops::uniform(&g, &a_shape, 1, 1)?;
        let b = ops::uniform(&g, &b_shape, 1, 2)?;
        let class = ops::matmul_shape_class(1, m, k, n);
        let mut line = format!("{label} [{class}]:");
        let mut times = Vec::new();
        for v in ["shuffle", "packed"] {
            if let Some(why) = g.variant_unsupported("matmul", v) {
                line += &format!("  {v}: cannot run here ({why})");
                continue;
            }
            g.force_kernels(&format!("matmul={v}"))?;
            let s = best(&g, || g.no_grad(|| ops::matmul(&a, &b, ta, tb)).map(drop))?;
            let gflops = 2.0 * (m * k * n) as f64 / s / 1e9;
            line += &format!("  {v} {:.2} ms {gflops:.2} GFLOP/s", s * 1e3);
            times.push(s);
        }
        if let [s, p] = times[..] {
            line += &format!("  packed {:.2}×", s / p);
        }
        println!("{line}");
    }
    Ok(())
}
