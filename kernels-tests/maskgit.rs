//! MaskGIT (spec emerald.md §5): the schedule, the batched lowest-n selection (exact, ties to
//! the lower index), confidences vs CPU, and the training mask's counts and uniformity.

mod common;
use common::*;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops::{self, Count};
use rand::Rng;

#[test]
fn schedule_is_the_cosine_one() {
    assert_eq!(ops::maskgit_schedule(3, 512), vec![512, 443, 256]);
    assert_eq!(ops::maskgit_schedule(1, 512), vec![512]);
    let s8 = ops::maskgit_schedule(8, 512);
    assert_eq!(s8[0], 512);
    assert!(s8.windows(2).all(|w| w[0] > w[1]) && s8[7] >= 1, "{s8:?}");
}

#[test]
fn selection_matches_cpu_with_ties_and_fixed_tokens_for_every_variant() {
    let Some(g) = gpu() else { return };
    for v in variant_names("maskgit") {
        // Both classes (rows of ≤ 128 tokens and longer) on the variant.
        g.force_kernels(&format!("maskgit={v}")).expect("force");
        selection_matches_cpu(&g, v);
    }
}

fn selection_matches_cpu(g: &emerald_wgpu::Gpu, v: &str) {
    let mut r = rng(140);
    for (n, l) in [
        (1, 1),
        (3, 17),
        (17, 3),
        (64, 64),
        (3, 129),
        (257, 512),
        (1024, 512),
        (5, 1000),
    ] {
        // Quantised confidences make ties common; some tokens fixed at +∞.
        let cv: Vec<f32> = rand_vec(&mut r, n * l, 0.0, 1.0)
            .into_iter()
            .map(|u| if u > 0.9 { 3.0e38 } else { (u * 20.0).floor() })
            .collect();
        let conf = g.upload("conf", &[n, l], &cv).expect("conf");
        let cc = CpuTensor::from_f32(&[n, l], &cv);
        for fixed in [1, l / 2, l] {
            let m = ops::maskgit_select(&conf, Count::Fixed(fixed)).expect("select");
            assert_close(
                &format!("{v}: select n={n} l={l} fixed {fixed}"),
                &read(&m),
                &cpu::maskgit_select(&cc, &vec![fixed; n]),
                0.0,
                0.0,
            );
        }
        let counts: Vec<usize> = rand_vec(&mut r, n, 1.0, l as f32 + 1.0)
            .into_iter()
            .map(|v| (v as usize).min(l))
            .collect();
        let ct = g
            .upload(
                "counts",
                &[n],
                &counts.iter().map(|&c| c as f32).collect::<Vec<_>>(),
            )
            .expect("counts");
        let m = ops::maskgit_select(&conf, Count::PerSample(&ct)).expect("select");
        assert_close(
            &format!("{v}: select n={n} l={l} per-sample"),
            &read(&m),
            &cpu::maskgit_select(&cc, &counts),
            0.0,
            0.0,
        );
    }
}

#[test]
fn confidence_matches_cpu() {
    let Some(g) = gpu() else { return };
    let mut r = rng(141);
    for (n, l, k) in [(1, 1, 32), (3, 17, 32), (4, 512, 32)] {
        let (lg, lc) = pair(&g, &mut r, &[n, l, k], -3.0, 3.0);
        let idx: Vec<f32> = rand_vec(&mut r, n * l, 0.0, k as f32)
            .into_iter()
            .map(|v| v.floor().min(k as f32 - 1.0))
            .collect();
        let sc = cpu::one_hot(&CpuTensor::from_f32(&[n, l], &idx), k);
        let st = g.upload("stoch", &[n, l, k], &sc.to_f32()).expect("stoch");
        let pv: Vec<f32> = rand_vec(&mut r, n * l, 0.0, 1.0)
            .into_iter()
            .map(|u| if u < 0.3 { 0.0 } else { 1.0 })
            .collect();
        let prev = g.upload("prev", &[n, l], &pv).expect("prev");
        let pc = CpuTensor::from_f32(&[n, l], &pv);
        let got = read(&ops::maskgit_confidence(&lg, &st, Some(&prev), 7, 3).expect("conf"));
        let want = cpu::maskgit_confidence(&lc, &sc, Some(&pc), 7, 3);
        for (i, (&gv, &w)) in got.iter().zip(&want.data).enumerate() {
            if w >= 3.0e38 {
                assert_eq!(gv, 3.0e38, "fixed token {i}");
                continue;
            }
            // ln p is a K-term f32 softmax; the Gumbel term is ill-conditioned as u → 1
            // (see random.rs): 1e-5 + 4·ulp(1)·e^gumbel.
            let gum = w
                - (cpu::softmax(
                    &CpuTensor::new(&[k], lc.data[i * k..(i + 1) * k].to_vec()),
                    false,
                )
                .data)
                    .iter()
                    .zip(&sc.data[i * k..(i + 1) * k])
                    .map(|(p, s)| p * s)
                    .sum::<f64>()
                    .ln();
            let tol = 2e-5 + 4.0 * f32::EPSILON as f64 * gum.exp();
            assert!((gv as f64 - w).abs() <= tol, "token {i}: {gv} vs {w}");
        }
    }
}

#[test]
fn training_mask_counts_and_uniformity() {
    let Some(g) = gpu() else { return };
    let (samples, l) = (2048, 512);
    let m = read(&ops::maskgit_train_mask(&g, samples, l, 11, 20).expect("mask"));
    let counts = ops::maskgit_train_counts(samples, l, 11, 20);
    for (i, &c) in counts.iter().enumerate() {
        let n: f32 = m[i * l..(i + 1) * l].iter().sum();
        assert_eq!(n, c, "sample {i}");
        assert!((1.0..=l as f32).contains(&c));
    }
    // E[n]/L = E[cos(π/2·r)] = 2/π; every token's masking frequency near it.
    let mean = counts.iter().sum::<f32>() as f64 / (samples * l) as f64;
    assert!(
        (mean - 2.0 / std::f64::consts::PI).abs() < 0.02,
        "mean masked fraction {mean}"
    );
    for t in [0, 1, 255, 511] {
        let f = (0..samples).filter(|&i| m[i * l + t] == 1.0).count() as f64 / samples as f64;
        assert!((f - mean).abs() < 0.05, "token {t}: {f} vs {mean}");
    }
}

/// A random 0/1 mask (N, L) with about `p` ones.
fn random_mask(r: &mut rand::rngs::StdRng, n: usize, l: usize, p: f32) -> Vec<f32> {
    rand_vec(r, n * l, 0.0, 1.0)
        .into_iter()
        .map(|u| if u < p { 1.0 } else { 0.0 })
        .collect()
}

/// `maskgit_tokens` against the CPU's where(mask, K, argmax(stoch)): exact (indices). Rows
/// with ties (several equal maxima: the first wins) as well as one-hot rows; K = 1, 5, 32;
/// one large case of more than a grid row of workgroups.
#[test]
fn pass_tokens_match_cpu_argmax_and_where() {
    let Some(g) = gpu() else { return };
    let mut r = rng(142);
    for (n, l, k) in [(1, 1, 1), (3, 17, 5), (2, 257, 32), (64, 1100, 32)] {
        // Values on a coarse grid, so rows have ties.
        let sv: Vec<f32> = rand_vec(&mut r, n * l * k, 0.0, 4.0)
            .into_iter()
            .map(f32::floor)
            .collect();
        let st = g.upload("stoch", &[n, l, k], &sv).expect("stoch");
        let mv = random_mask(&mut r, n, l, 0.4);
        let mask = g.upload("mask", &[n, l], &mv).expect("mask");
        let got = read(&ops::maskgit_tokens(&mask, &st, k).expect("tokens"));
        let classes = cpu::argmax(&CpuTensor::from_f32(&[n, l, k], &sv));
        let kt = CpuTensor::from_f32(&[1, 1], &[k as f32]);
        let want = cpu::where_select(&CpuTensor::from_f32(&[n, l], &mv), &kt, &classes);
        assert_close(&format!("tokens ({n}, {l}, {k})"), &got, &want, 0.0, 0.0);
    }
    let st = g.zeros(&[2, 3, 4]).expect("s");
    let bad = g.zeros(&[2, 4]).expect("m");
    assert!(ops::maskgit_tokens(&bad, &st, 4).is_err());
}

/// `maskgit_merge` against the ops it fuses on this device, bit for bit (the same sampling
/// code, the same draws), and its kept rows against the CPU exactly; K = 1, 17, 32, with
/// unimix, and one large case.
#[test]
fn pass_merge_is_the_sample_and_two_wheres_it_replaces() {
    let Some(g) = gpu() else { return };
    let mut r = rng(143);
    for (n, l, k, mix) in [
        (1, 1, 1, 0.0),
        (3, 17, 17, 0.01),
        (2, 257, 32, 0.01),
        (64, 1100, 32, 0.0),
    ] {
        let (pred, pc) = pair(&g, &mut r, &[n, l, k], -3.0, 3.0);
        let (logits, lc) = pair(&g, &mut r, &[n, l, k], -3.0, 3.0);
        let (stoch, sc) = pair(&g, &mut r, &[n, l, k], 0.0, 1.0);
        let mv = random_mask(&mut r, n, l, 0.5);
        let mask = g.upload("mask", &[n, l], &mv).expect("mask");
        let (seed, stream) = (11, 4);
        let (ml, ms) =
            ops::maskgit_merge(&mask, &pred, &logits, &stoch, mix, seed, stream).expect("merge");
        let fresh = ops::categorical_sample(&pred, mix, seed, stream).expect("sample");
        let m3 = mask.reshape(&[n, l, 1]).expect("m3");
        let want_l = read(&ops::where_select(&m3, &pred, &logits).expect("w"));
        let want_s = read(&ops::where_select(&m3, &fresh, &stoch).expect("w"));
        let what = format!("merge ({n}, {l}, {k})");
        assert_eq!(read(&ml), want_l, "{what}: logits");
        assert_eq!(read(&ms), want_s, "{what}: stoch");
        // And against the CPU: kept rows exactly; re-predicted rows are pred's and one-hot.
        let mc = CpuTensor::from_f32(&[n, l, 1], &mv);
        let cl = cpu::where_select(&mc, &pc, &lc);
        assert_close(&format!("{what}: logits vs cpu"), &read(&ml), &cl, 0.0, 0.0);
        let got_s = read(&ms);
        for t in 0..n * l {
            let row = &got_s[t * k..(t + 1) * k];
            if mv[t] == 0.0 {
                let want: Vec<f32> = sc.data[t * k..(t + 1) * k]
                    .iter()
                    .map(|&v| v as f32)
                    .collect();
                assert_eq!(row, &want[..], "{what}: kept row {t}");
            } else {
                assert_eq!(row.iter().sum::<f32>(), 1.0, "{what}: row {t} one-hot");
            }
        }
    }
    let x = g.zeros(&[2, 3, 4]).expect("x");
    let bad = g.zeros(&[3, 2]).expect("m");
    assert!(ops::maskgit_merge(&bad, &x, &x, &x, 0.0, 1, 2).is_err());
}

/// `maskgit_step` against the four ops it fuses on this device, bit for bit (the merge or
/// the first pass's sample, the next confidences, the `count` selection, the tokens), and
/// its mask and tokens against the CPU's selection of those confidences and its argmax;
/// awkward token counts (1, 3, 17, 65, 128: the `short` class's longest), K = 1, 4, 17,
/// counts 1 to L, first and later passes, and a large batch split over the grid's y.
#[test]
fn pass_step_is_the_merge_confidence_selection_and_tokens_it_replaces() {
    let Some(g) = gpu() else { return };
    g.force_kernels("maskgit=count").expect("force");
    let mut r = rng(144);
    for (n, l, k, count, first, mix) in [
        (1, 1, 1, 1, true, 0.0),
        (3, 3, 4, 2, false, 0.01),
        (17, 17, 17, 5, true, 0.01),
        (5, 65, 4, 33, false, 0.0),
        (2, 128, 4, 128, false, 0.01),
        (70_000, 3, 2, 1, false, 0.0),
    ] {
        let (pred, _) = pair(&g, &mut r, &[n, l, k], -3.0, 3.0);
        let (logits, _) = pair(&g, &mut r, &[n, l, k], -3.0, 3.0);
        // The kept samples one-hot, as a decoding's are.
        let sv: Vec<f32> = (0..n * l)
            .flat_map(|_| {
                let c = (r.random_range(0.0..1.0f32) * k as f32) as usize % k;
                (0..k).map(move |j| if j == c { 1.0 } else { 0.0 })
            })
            .collect();
        let stoch = g.upload("stoch", &[n, l, k], &sv).expect("stoch");
        let mv = random_mask(&mut r, n, l, 0.5);
        let mask = g.upload("mask", &[n, l], &mv).expect("mask");
        let (seed, streams, token) = (7, (20, 31), k);
        let m = (!first).then_some(&mask);
        let (pl, ps) = if first {
            (&pred, &pred)
        } else {
            (&logits, &stoch)
        };
        let got = ops::maskgit_step(&pred, m, pl, ps, mix, seed, streams, count, token)
            .expect("step")
            .expect("applies under count");
        let (wl, ws) = if first {
            (
                pred.clone(),
                ops::categorical_sample(&pred, mix, seed, streams.0).expect("sample"),
            )
        } else {
            ops::maskgit_merge(&mask, &pred, &logits, &stoch, mix, seed, streams.0).expect("merge")
        };
        let conf = ops::maskgit_confidence(&wl, &ws, m, seed, streams.1).expect("conf");
        let wm = ops::maskgit_select(&conf, Count::Fixed(count)).expect("select");
        let wt = ops::maskgit_tokens(&wm, &ws, token).expect("tokens");
        let what = format!("step ({n}, {l}, {k}) count {count} first {first}");
        assert_eq!(read(&got.logits), read(&wl), "{what}: logits");
        assert_eq!(read(&got.stoch), read(&ws), "{what}: stoch");
        assert_eq!(read(&got.mask), read(&wm), "{what}: mask");
        assert_eq!(read(&got.tokens), read(&wt), "{what}: tokens");
        if n * l <= 4096 {
            let cc = CpuTensor::from_f32(&[n, l], &read(&conf));
            let want_m = cpu::maskgit_select(&cc, &vec![count; n]);
            assert_close(
                &format!("{what}: mask vs cpu"),
                &read(&got.mask),
                &want_m,
                0.0,
                0.0,
            );
            let classes = cpu::argmax(&CpuTensor::from_f32(&[n, l, k], &read(&got.stoch)));
            let kt = CpuTensor::from_f32(&[1, 1], &[token as f32]);
            let want_t = cpu::where_select(&want_m, &kt, &classes);
            assert_close(
                &format!("{what}: tokens vs cpu"),
                &read(&got.tokens),
                &want_t,
                0.0,
                0.0,
            );
        }
    }
    // Declines under `bitonic` and on a tape; names a bad mask.
    let (x, _) = pair(&g, &mut r, &[2, 8, 4], -1.0, 1.0);
    g.force_kernels("maskgit=bitonic").expect("force");
    assert!(
        ops::maskgit_step(&x, None, &x, &x, 0.0, 1, (2, 3), 4, 4)
            .expect("ok")
            .is_none()
    );
    g.force_kernels("maskgit=count").expect("force");
    let xp = g.param("x", &[2, 8, 4], &read(&x)).expect("param");
    let tape = g.tape().expect("tape");
    assert!(
        ops::maskgit_step(&xp, None, &xp, &xp, 0.0, 1, (2, 3), 4, 4)
            .expect("ok")
            .is_none()
    );
    drop(tape);
    let bad = g.zeros(&[2, 7]).expect("m");
    let e = ops::maskgit_step(&x, Some(&bad), &x, &x, 0.0, 1, (2, 3), 4, 4)
        .err()
        .expect("a shape error");
    assert!(e.to_string().contains("maskgit_step"), "{e}");
}
