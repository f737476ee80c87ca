//! Softmax and log-softmax along the last axis. Tolerance: one exp, a sum over the row and
//! a division in f32: 1e-6 absolute + 1e-5 relative.

mod common;
use common::*;
use emerald_wgpu::cpu;
use emerald_wgpu::engine::ops;

#[test]
fn softmax_and_log_softmax_match_cpu_forward_and_backward() {
    let Some(g) = gpu() else { return };
    let mut r = rng(30);
    for s in [
        vec![1],
        vec![3],
        vec![17, 3],
        vec![2, 257],
        vec![5, 17],
        vec![3, 1, 255],
    ] {
        for log in [false, true] {
            let f = |x: &emerald_wgpu::Tensor| {
                if log {
                    ops::log_softmax(x)
                } else {
                    ops::softmax(x)
                }
            };
            let (x, xc) = param_pair(&g, &mut r, &s, -8.0, 8.0);
            let y = f(&x).expect("softmax");
            assert_close(
                &format!("log={log} {s:?}"),
                &read(&y),
                &cpu::softmax(&xc, log),
                1e-6,
                1e-5,
            );
            let w = cpu_rand(&mut r, &s, -1.0, 1.0);
            let want = cpu::softmax_backward(&xc, &w, log);
            let got = gpu_grad(&g, &x, &w, |x| f(x).expect("softmax"));
            assert_close(&format!("d log={log} {s:?}"), &got, &want, 1e-6, 1e-5);
            check_fd(&format!("log={log} {s:?}"), &xc, &want, |x| {
                dot(&cpu::softmax(x, log), &w)
            });
        }
    }
}

#[test]
fn softmax_is_stable_for_large_logits_and_large_tensors() {
    let Some(g) = gpu() else { return };
    let mut r = rng(31);
    let (x, xc) = pair(&g, &mut r, &[4096, 257], -80.0, 80.0);
    assert_close(
        "softmax large",
        &read(&ops::softmax(&x).expect("s")),
        &cpu::softmax(&xc, false),
        1e-6,
        1e-5,
    );
    assert_close(
        "log_softmax large",
        &read(&ops::log_softmax(&x).expect("s")),
        &cpu::softmax(&xc, true),
        1e-4,
        1e-5,
    );
}
