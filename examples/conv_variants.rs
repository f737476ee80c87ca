//! The `conv` variants side by side on the paper model's convolutions: forward alone, and
//! forward + backward (input and weight gradients), best of 3 after one untimed run.
//!
//! `cargo run --release --example conv_variants [FRAMES] [learn]` (default 64 frames; `learn`:
//! the `learn` preset's narrow layers instead). A diagnostic, not a test: the figures are this
//! machine's (BENCHMARKS.md, issues 25 and 43).

use emerald_wgpu::Gpu;
use emerald_wgpu::engine::ops::{self, ConvSpec};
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
    let frames: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse().unwrap_or(64))
        .unwrap_or(64);
    let learn = std::env::args().nth(2).as_deref() == Some("learn");
    let g = Gpu::from_arg(None)?;
    // (side, Cin, Cout, K, stride, transposed): the encoder's stage and residual convolutions
    // and its head, then the decoder's transposed convolutions (spec emerald.md §3.1).
    let paper = [
        (64, 3, 32, 4, 2, false),
        (32, 32, 32, 3, 1, false),
        (32, 32, 64, 4, 2, false),
        (16, 64, 64, 3, 1, false),
        (16, 64, 128, 4, 2, false),
        (8, 128, 128, 3, 1, false),
        (8, 128, 256, 4, 2, false),
        (4, 256, 256, 3, 1, false),
        (4, 256, 1024, 3, 1, false),
        (4, 256, 128, 4, 2, true),
        (8, 128, 64, 4, 2, true),
        (16, 64, 32, 4, 2, true),
        (32, 32, 3, 4, 2, true),
    ];
    // The `learn` preset's: stages 8, 8, 16, 16, no residual blocks.
    let narrow = [
        (64, 3, 8, 4, 2, false),
        (32, 8, 8, 4, 2, false),
        (16, 8, 16, 4, 2, false),
        (8, 16, 16, 4, 2, false),
        (4, 16, 16, 4, 2, true),
        (8, 16, 8, 4, 2, true),
        (16, 8, 8, 4, 2, true),
        (32, 8, 3, 4, 2, true),
    ];
    let cases: &[_] = if learn { &narrow } else { &paper };
    println!("{} frames on {}", frames, g.adapter_info().name);
    for &(side, cin, cout, k, s, transposed) in cases {
        let x = ops::uniform(&g, &[frames, side, side, cin], 1, 1)?.into_leaf();
        let w = ops::uniform(&g, &[k, k, cin, cout], 1, 2)?.into_leaf();
        let conv = || {
            if transposed {
                ops::conv_transpose2d(&x, &w, None, k, s, 1)
            } else {
                ops::conv2d(&x, &w, None, ConvSpec::new(k, s, (k - 1) / 2))
            }
        };
        let kind = if transposed { "convT" } else { "conv" };
        let mut line = format!("{kind} {side}×{side}×{cin} → {cout} k{k} s{s}:");
        for v in ["im2col", "implicit", "packed"] {
            if let Some(why) = g.variant_unsupported("conv", v) {
                line += &format!("  {v}: cannot run here ({why})");
                continue;
            }
            g.force_kernels(&format!("conv={v}"))?;
            let both = best(&g, || {
                let tape = g.tape()?;
                let y = conv()?;
                tape.backward(&ops::sum_all(&y)?)
            })?;
            let fwd = best(&g, || g.no_grad(conv).map(drop))?;
            line += &format!("  {v} {fwd:.3} s forward, {both:.3} s with backward");
        }
        println!("{line}");
    }
    Ok(())
}
