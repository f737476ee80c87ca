//! World model: configurations, encoder and decoder shapes at the tiny
//! and paper sizes, gradients through the straight-through latent to every CNN parameter, and
//! a tiny autoencoder that learns a fixed batch.

use emerald_wgpu::Gpu;
use emerald_wgpu::engine::ops;
use emerald_wgpu::engine::optim::AdamConfig;
use emerald_wgpu::model::{Decoder, Encoder, WmConfig};
use emerald_wgpu::nn::ParamBuilder;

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

/// Frames with structure, as game frames have: colour ramps that shift per frame.
fn frames(n: usize, side: usize) -> Vec<f32> {
    (0..n * side * side * 3)
        .map(|i| {
            let (c, x, y, f) = (
                i % 3,
                (i / 3) % side,
                (i / (3 * side)) % side,
                i / (3 * side * side),
            );
            ((x + 2 * y + 3 * f + 5 * c) % 8) as f32 / 8.0 - 0.5
        })
        .collect()
}

fn images(n: usize, side: usize) -> Vec<f32> {
    (0..n * side * side * 3)
        .map(|i| ((i * 7919 % 255) as f32) / 255.0 - 0.5)
        .collect()
}

#[test]
fn configurations_are_consistent() {
    WmConfig::paper().validate().expect("paper");
    WmConfig::tiny().validate().expect("tiny");
    assert_eq!(WmConfig::paper().tokens(), 512);
    assert_eq!(WmConfig::paper().latent_channels(), 1024);
    let mut bad = WmConfig::tiny();
    bad.image = 12;
    assert!(bad.validate().is_err());
}

#[test]
fn encoder_and_decoder_shapes_at_tiny_and_paper_sizes() {
    let Some(g) = gpu() else { return };
    for cfg in [WmConfig::tiny(), WmConfig::paper()] {
        let mut pb = ParamBuilder::new(0);
        let enc = Encoder::new(&mut pb, &cfg);
        let dec = Decoder::new(&mut pb, &cfg);
        let p = pb.finish(&g, "wm").expect("params");
        let x = g
            .upload("img", &[2, cfg.image, cfg.image, 3], &images(2, cfg.image))
            .expect("x");
        let logits = enc.forward(&p, &x).expect("encoder");
        assert_eq!(
            logits.shape(),
            [2, cfg.grid * cfg.grid, cfg.groups, cfg.classes]
        );
        let z = ops::categorical_sample(&logits, 0.01, 1, 2).expect("z");
        let h = g.zeros(&[2, cfg.width]).expect("h");
        let y = dec.forward(&p, &z, &h).expect("decoder");
        assert_eq!(y.shape(), [2, cfg.image, cfg.image, 3]);
        assert!(y.to_vec().expect("read").iter().all(|v| v.is_finite()));
    }
}

#[test]
fn a_tiny_autoencoder_learns_a_fixed_batch_through_the_latent() {
    let Some(g) = gpu() else { return };
    let cfg = WmConfig::tiny();
    let mut pb = ParamBuilder::new(3);
    let enc = Encoder::new(&mut pb, &cfg);
    let dec = Decoder::new(&mut pb, &cfg);
    let mut p = pb.finish(&g, "wm").expect("params");
    let x = g
        .upload("img", &[4, cfg.image, cfg.image, 3], &images(4, cfg.image))
        .expect("x");
    // A fixed non-zero h, so the decoder's h path has gradients too.
    let hv: Vec<f32> = (0..4 * cfg.width)
        .map(|i| ((i * 31 % 17) as f32 - 8.0) / 8.0)
        .collect();
    let h = g.upload("h", &[4, cfg.width], &hv).expect("h");
    let adam = AdamConfig {
        lr: 3e-3,
        clip: Some(1000.0),
        ..AdamConfig::default()
    };
    let mut first = None;
    let mut last = 0.0;
    for step in 0..150u64 {
        let tape = g.tape().expect("tape");
        let logits = enc.forward(&p, &x).expect("enc");
        let z = ops::categorical_sample(&logits, 0.01, 5, step).expect("z");
        let y = dec.forward(&p, &z, &h).expect("dec");
        // Σ over pixels, mean over frames (spec §6 L_rec).
        let d = y.sub(&x).and_then(|d| d.square()).expect("sq");
        let loss = ops::sum_all(&d)
            .and_then(|s| s.mul_scalar(1.0 / 4.0))
            .expect("loss");
        tape.backward(&loss).expect("backward");
        if step == 0 {
            // Every encoder and decoder parameter received a gradient (through the
            // straight-through sample for the encoder).
            for t in p.group.params() {
                let s: f32 = t
                    .grad()
                    .expect("grad")
                    .to_vec()
                    .expect("read")
                    .iter()
                    .map(|v| v.abs())
                    .sum();
                assert!(s > 0.0, "{} got no gradient", t.name());
            }
        }
        p.group.adam_step(&adam).expect("adam");
        let l = loss.item().expect("loss");
        first.get_or_insert(l);
        last = l;
    }
    let first = first.expect("ran");
    assert!(last < first / 3.0, "reconstruction loss {first} → {last}");
}

#[test]
fn transformer_memory_carries_a_segment_exactly_like_one_long_segment() {
    use emerald_wgpu::model::{ActionMixer, LatentProjection, TemporalTransformer};
    use emerald_wgpu::nn::Dropout;
    let Some(g) = gpu() else { return };
    let mut cfg = WmConfig::tiny();
    cfg.context = 8;
    let mut pb = ParamBuilder::new(9);
    let proj = LatentProjection::new(&mut pb, "proj", &cfg);
    let mixer = ActionMixer::new(&mut pb, &cfg);
    let tf = TemporalTransformer::new(&mut pb, &cfg);
    let p = pb.finish(&g, "wm").expect("params");
    let (b, t) = (2, 6);
    let zv: Vec<f32> = (0..b * t * 64)
        .map(|i| ((i * 37 % 19) as f32 - 9.0) / 3.0)
        .collect();
    let zl = g.upload("zl", &[b * t, 4, 4, 4], &zv).expect("zl");
    let z = ops::categorical_mode(&zl).expect("z");
    let e = proj
        .forward(&p, &z)
        .expect("proj")
        .reshape(&[b, t, cfg.width])
        .expect("r");
    let a = ops::one_hot(
        &g.upload(
            "a",
            &[b, t],
            &[0., 1., 2., 0., 1., 2., 2., 1., 0., 2., 1., 0.],
        )
        .expect("a"),
        3,
    )
    .expect("oh");
    let x = mixer.forward(&p, &e, &a).expect("mix");
    let fv = [0., 0., 0., 1., 0., 0., 0., 0., 0., 0., 0., 0.];
    let flags = g.upload("flags", &[b, t], &fv).expect("flags");
    let (whole, mem_whole) = tf
        .forward(&p, &x, &flags, None, false, Dropout::OFF)
        .expect("whole");
    assert_eq!(whole.shape(), [b, t, cfg.width]);
    assert_eq!(mem_whole.len(), 6);
    // Two segments of 3 with the memory handed over.
    let x1 = ops::slice(&x, 1, 0, 3).expect("x1");
    let x2 = ops::slice(&x, 1, 3, 3).expect("x2");
    let f1 = ops::slice(&flags, 1, 0, 3).expect("f1");
    let f2 = ops::slice(&flags, 1, 3, 3).expect("f2");
    let (_, mem) = tf
        .forward(&p, &x1, &f1, None, false, Dropout::OFF)
        .expect("first");
    let (second, mem2) = tf
        .forward(&p, &x2, &f2, Some(&mem), false, Dropout::OFF)
        .expect("second");
    let want = ops::slice(&whole, 1, 3, 3)
        .expect("tail")
        .to_vec()
        .expect("read");
    let got = second.to_vec().expect("read");
    for (i, (x, y)) in got.iter().zip(&want).enumerate() {
        assert!((x - y).abs() < 1e-5, "position {i}: {x} vs {y}");
    }
    assert_eq!(mem2.len(), 6);
    // The memory slides to the context: 6 + 6 > 8 keeps the last 8.
    let (_, mem3) = tf
        .forward(&p, &x, &flags, Some(&mem2), false, Dropout::OFF)
        .expect("third");
    assert_eq!(mem3.len(), 8);
}

#[test]
fn the_tiny_world_model_trains_on_a_fixed_batch() {
    use emerald_wgpu::model::{Batch, WorldModel};
    let Some(g) = gpu() else { return };
    let cfg = WmConfig::tiny();
    let mut wm = WorldModel::new(&g, cfg.clone(), 5).expect("world model");
    let (b, t) = (2, 4);
    let side = cfg.image;
    let obs = g
        .upload("obs", &[b, t, side, side, 3], &frames(b * t, side))
        .expect("obs");
    let av = [0., 1., 2., 1., 0., 2., 2., 0.];
    let actions =
        ops::one_hot(&g.upload("a", &[b, t], &av).expect("a"), cfg.actions).expect("actions");
    let rewards = g
        .upload("r", &[b, t], &[0., 1., 0., 0., 0.1, 0., -1., 0.])
        .expect("r");
    let continues = g
        .upload("c", &[b, t], &[1., 1., 1., 0., 1., 1., 1., 1.])
        .expect("c");
    let is_first = g
        .upload("f", &[b, t], &[1., 0., 0., 0., 1., 0., 1., 0.])
        .expect("f");
    let batch = Batch {
        obs,
        actions,
        rewards,
        continues,
        is_first,
    };
    let adam = AdamConfig {
        lr: 6e-3,
        eps: 1e-8,
        clip: Some(1000.0),
        ..AdamConfig::default()
    };
    let mut first = None;
    let mut last = None;
    let mut memory = None;
    for step in 0..300 {
        // Each step continues the same sequences: the memory carries over (TBTT).
        let (l, m) = wm
            .train_step(
                &batch,
                if step % 2 == 1 { memory.as_ref() } else { None },
                &adam,
                1,
                step,
            )
            .expect("step");
        for v in [l.total, l.rec, l.rew, l.con, l.dyn_, l.rep, l.mask] {
            assert!(v.is_finite(), "step {step}: {l:?}");
        }
        assert!(
            l.dyn_ >= 1.0 - 1e-6 && l.rep >= 1.0 - 1e-6,
            "free nats clip at 1: {l:?}"
        );
        memory = Some(m);
        if step % 50 == 0 {
            eprintln!("step {step}: {l:?}");
        }
        first.get_or_insert(l);
        last = Some(l);
    }
    let (first, last) = (first.expect("ran"), last.expect("ran"));
    // Seen here: 30.5 → 1.41 (21×) at 250 steps; the issue asks ≥ 10×.
    assert!(
        last.rec < first.rec / 10.0,
        "reconstruction {} → {}",
        first.rec,
        last.rec
    );
    assert!(
        last.total < first.total,
        "total {} → {}",
        first.total,
        last.total
    );
    assert!(
        wm.parameter_counts()
            .iter()
            .all(|(n, c)| !n.is_empty() && *c > 0)
    );
}

#[test]
fn checkpoints_round_trip_and_bad_files_are_clear_errors() {
    use emerald_wgpu::model::WorldModel;
    let Some(g) = gpu() else { return };
    let dir = std::env::temp_dir().join(format!("emerald-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("wm.safetensors");
    let a = WorldModel::new(&g, WmConfig::tiny(), 1).expect("a");
    let b = WorldModel::new(&g, WmConfig::tiny(), 2).expect("b");
    let name = "encoder.stage0.conv.weight";
    let va = a.params.get(name).expect("p").to_vec().expect("read");
    assert_ne!(
        va,
        b.params.get(name).expect("p").to_vec().expect("read"),
        "different seeds differ"
    );
    a.params.save(&path).expect("save");
    assert!(
        !dir.join("wm.safetensors.tmp").exists(),
        "the temporary file was renamed"
    );
    b.params.load(&path).expect("load");
    for t in a.params.group.params() {
        let other = b.params.get(t.name()).expect("same names");
        assert_eq!(
            t.to_vec().expect("read"),
            other.to_vec().expect("read"),
            "{}",
            t.name()
        );
    }
    // A truncated file and a different configuration are refused with a reason.
    let bytes = std::fs::read(&path).expect("read");
    let cut = dir.join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let e = b.params.load(&cut).expect_err("truncated");
    assert!(
        e.to_string().contains("not a valid safetensors file"),
        "{e}"
    );
    let mut other = WmConfig::tiny();
    other.width = 24;
    let c = WorldModel::new(&g, other, 1).expect("c");
    let e = c.params.load(&path).expect_err("other config");
    assert!(
        e.to_string().contains("F32")
            || e.to_string().contains("lacks")
            || e.to_string().contains("does not"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_step_returns_the_detached_posterior_and_the_attention_caches() {
    use emerald_wgpu::model::{Batch, WorldModel};
    let Some(g) = gpu() else { return };
    let cfg = WmConfig::tiny();
    let mut wm = WorldModel::new(&g, cfg.clone(), 5).expect("wm");
    let (b, t) = (2, 3);
    let side = cfg.image;
    let batch = Batch {
        obs: g
            .upload("obs", &[b, t, side, side, 3], &frames(b * t, side))
            .expect("obs"),
        actions: ops::one_hot(&g.zeros(&[b, t]).expect("a"), cfg.actions).expect("actions"),
        rewards: g.zeros(&[b, t]).expect("r"),
        continues: g.full(&[b, t], 1.0).expect("c"),
        is_first: g
            .upload("f", &[b, t], &[1., 0., 0., 1., 0., 0.])
            .expect("f"),
    };
    let adam = AdamConfig::default();
    let (_, mem, post) = wm.train_step_full(&batch, None, &adam, 0, 0).expect("step");
    assert_eq!(
        post.z.shape(),
        [b, t, cfg.grid * cfg.grid, cfg.groups, cfg.classes]
    );
    assert_eq!(post.h.shape(), [b, t, cfg.width]);
    assert!(!post.z.requires_grad() && !post.h.requires_grad());
    assert_eq!(post.kv.blocks.len(), cfg.blocks);
    assert_eq!(post.kv.blocks[0].k.shape(), [b, t, cfg.width]);
    // Second segment over the memory: the caches cover memory + segment.
    let (_, _, post2) = wm
        .train_step_full(&batch, Some(&mem), &adam, 0, 1)
        .expect("step");
    let th = t.min(cfg.context);
    assert_eq!(post2.kv.blocks[0].k.shape(), [b, th + t, cfg.width]);
    assert_eq!(post2.kv.flags.shape(), [b, th + t]);
}

/// TBTT: a memory hands its segment's last posterior latent to the next segment's first
/// input (mix(z_last, a_0)); the losses change when it is dropped, and an `is_first` at the
/// segment's start resets the input to the initial latent whatever the memory holds.
#[test]
fn the_memory_hands_the_last_latent_to_the_next_segment() {
    use emerald_wgpu::model::{Batch, WorldModel};
    let Some(g) = gpu() else { return };
    let cfg = WmConfig::tiny();
    let wm = WorldModel::new(&g, cfg.clone(), 6).expect("wm");
    let (b, t) = (2, 3);
    let side = cfg.image;
    let make = |first: [f32; 6]| Batch {
        obs: g
            .upload("obs", &[b, t, side, side, 3], &frames(b * t, side))
            .expect("obs"),
        actions: ops::one_hot(&g.full(&[b, t], 1.0).expect("a"), cfg.actions).expect("actions"),
        rewards: g.zeros(&[b, t]).expect("r"),
        continues: g.full(&[b, t], 1.0).expect("c"),
        is_first: g.upload("f", &[b, t], &first).expect("f"),
    };
    let losses = |batch: &Batch, mem: Option<&emerald_wgpu::model::Memory>| -> Vec<f32> {
        let (_, parts, _) = g.no_grad(|| wm.losses(batch, mem, 0, 1)).expect("losses");
        parts.iter().map(|p| p.item().expect("item")).collect()
    };
    let first = make([1., 0., 0., 1., 0., 0.]);
    let (_, _, mem) = g
        .no_grad(|| wm.losses(&first, None, 0, 0))
        .expect("segment 1");
    let last_z = mem
        .last_z
        .clone()
        .expect("the memory carries the last latent");
    assert_eq!(
        last_z.shape(),
        [b, cfg.grid * cfg.grid, cfg.groups, cfg.classes]
    );
    let mut without = mem.clone();
    without.last_z = None;
    let cont = make([0.; 6]);
    let (with_z, no_z) = (losses(&cont, Some(&mem)), losses(&cont, Some(&without)));
    assert_ne!(
        with_z, no_z,
        "the handed-over latent must change the next segment"
    );
    let reset = make([1., 0., 0., 1., 0., 0.]);
    assert_eq!(
        losses(&reset, Some(&mem)),
        losses(&reset, Some(&without)),
        "is_first at the segment start resets the input"
    );
}

#[test]
fn heads_started_from_the_prefill_predict_its_marginals() {
    use emerald_wgpu::model::WorldModel;
    let Some(g) = gpu() else { return };
    let cfg = WmConfig::tiny();
    let wm = WorldModel::new(&g, cfg.clone(), 5).expect("wm");
    // Three rewards of 0 and one of 1: symlog(1) = ln 2 lies 0.40 of the way from bin 131 to
    // bin 132 of linspace(−20, 20, 255), so the histogram is 3/4 at bin 127, 0.6/4 at 131,
    // 0.4/4 at 132 (mixed with 1 % uniform); three continues of 1 and one of 0.
    wm.init_head_biases(&[0.0, 0.0, 1.0, 0.0], &[1.0, 1.0, 0.0, 1.0])
        .expect("init");
    let bias = |name: &str| {
        wm.params
            .group
            .param(name)
            .expect(name)
            .to_vec()
            .expect("read")
    };
    let logits = bias("reward.out.bias");
    let z: f64 = logits.iter().map(|&l| (l as f64).exp()).sum();
    let p: Vec<f64> = logits.iter().map(|&l| (l as f64).exp() / z).collect();
    let u = 0.01 / 255.0;
    let pos = (2f64.ln() + 20.0) / (40.0 / 254.0) - 131.0;
    for (k, want) in [
        (127, 0.99 * 0.75 + u),
        (131, 0.99 * (1.0 - pos) / 4.0 + u),
        (132, 0.99 * pos / 4.0 + u),
        (0, u),
        (200, u),
    ] {
        assert!((p[k] - want).abs() < 1e-5, "bin {k}: {} vs {want}", p[k]);
    }
    // The reward output's weights are zero at initialisation, so every state predicts
    // exactly this distribution.
    assert!(bias("reward.out.weight").iter().all(|&w| w == 0.0));
    let c = bias("continue.out.bias");
    assert!(
        (c[0] as f64 - 3f64.ln()).abs() < 1e-6,
        "continue logit {c:?}"
    );
    assert!(
        wm.init_head_biases(&[], &[]).is_err(),
        "an empty replay is refused"
    );
}
