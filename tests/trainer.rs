//! `emerald-wgpu train` and `eval` end to end through the binary (issue 7): a short tiny
//! run writes its files; a run killed with SIGKILL at a random point and resumed ends with
//! bit-identical weights and optimizer state to an uninterrupted one; a corrupted checkpoint
//! is refused with the previous one kept; bad arguments fail with clear errors; the random
//! policy's evaluation matches crafter.md §3.2.

mod common;

use safetensors::SafeTensors;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_emerald-wgpu");

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "emerald-trainer-test-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run(args: &[&str]) -> Output {
    let out = Command::new(BIN)
        .args(args)
        .output()
        .expect("run the binary");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "the binary panicked: {err}");
    out
}

/// A tiny run of 96 frames: prefill 32, one update every 4 frames, checkpoints every 4.
fn train_args(d: &Path) -> Vec<String> {
    [
        "train",
        "--preset",
        "tiny",
        "--seed",
        "7",
        "--steps",
        "96",
        "--quiet",
        "--set",
        "checkpoint_every=4",
        "--run-dir",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([d.display().to_string()])
    .collect()
}

#[test]
fn tiny_train_runs_end_to_end_and_resumes_bit_identically_after_sigkill() {
    if !common::trainer_ready() {
        return;
    }
    // Uninterrupted.
    let a = dir("a");
    let args: Vec<String> = train_args(&a);
    let out = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "config.toml",
        "checkpoint.safetensors",
        "metrics.jsonl",
        "replay.bin",
    ] {
        assert!(a.join(f).exists(), "{f} missing");
    }
    let metrics = std::fs::read_to_string(a.join("metrics.jsonl")).expect("metrics");
    let lines: Vec<serde_json::Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert!(!lines.is_empty());
    let last = lines.last().expect("a line");
    assert!(
        last["loss_wm"].as_f64().is_some_and(f64::is_finite),
        "{last}"
    );
    // 17 updates (at 32, 36, …, 96 frames), a metrics line every 5.
    assert_eq!(last["updates"], 15, "{last}");
    // The picture tools on that run: dream (16 real frames, 8 reconstructed, 8 imagined)
    // and plot write PNGs of the expected sizes.
    let png_size = |p: &Path| {
        let dec = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(p).expect("png"),
        ));
        let r = dec.read_info().expect("a PNG");
        (r.info().width as usize, r.info().height as usize)
    };
    let dream = a.join("dream.png");
    let ds = dream.display().to_string();
    let ad = a.display().to_string();
    let out = run(&[
        "dream",
        "--run-dir",
        &ad,
        "--out",
        &ds,
        "--context",
        "8",
        "--horizon",
        "8",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        png_size(&dream),
        emerald_wgpu::trainer::dream::grid_size(16)
    );
    let out = run(&["plot", "--run-dir", &ad]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        png_size(&a.join("curves.png")),
        emerald_wgpu::trainer::plot::SIZE
    );
    // Killed at a pseudo-random point after its first checkpoint, then resumed.
    let b = dir("b");
    let args: Vec<String> = train_args(&b);
    let mut child = Command::new(BIN)
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let t0 = Instant::now();
    while !b.join("checkpoint.safetensors").exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "no checkpoint after 10 minutes"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let extra = (std::process::id() as u64 * 2654435761) % 1500;
    std::thread::sleep(Duration::from_millis(extra));
    assert!(
        child.try_wait().expect("poll").is_none(),
        "the run ended before it could be killed"
    );
    child.kill().expect("SIGKILL");
    let _ = child.wait();
    eprintln!("killed {extra} ms after the first checkpoint");
    let out = run(&[
        "train",
        "--resume",
        "--quiet",
        "--run-dir",
        &b.display().to_string(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // It resumed from a checkpoint in mid-run ("resuming … at F frames, U updates").
    let resumed: u64 = err
        .split(" updates")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|u| u.parse().ok())
        .expect("the resume line");
    assert!(
        (4..17).contains(&resumed),
        "resumed at {resumed} updates: {err}"
    );
    let (ta, tb) = (
        common::checkpoint_tensors(&a.join("checkpoint.safetensors")),
        common::checkpoint_tensors(&b.join("checkpoint.safetensors")),
    );
    assert_eq!(ta.len(), tb.len());
    for ((na, da), (nb, db)) in ta.iter().zip(&tb) {
        assert_eq!(na, nb);
        assert!(
            da == db,
            "`{na}` differs between the uninterrupted and the resumed run"
        );
    }
    // Both runs overlaid in one picture; several runs need --out.
    let (ad, bd) = (a.display().to_string(), b.display().to_string());
    let cmp = a.join("cmp.png");
    let out = run(&[
        "plot",
        "--run-dir",
        &ad,
        "--run-dir",
        &bd,
        "--out",
        &cmp.display().to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(png_size(&cmp), emerald_wgpu::trainer::plot::SIZE);
    let out = run(&["plot", "--run-dir", &ad, "--run-dir", &bd]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("give --out FILE.png"));
    // A corrupted checkpoint is refused, the previous one kept.
    let ck = b.join("checkpoint.safetensors");
    let bytes = std::fs::read(&ck).expect("read");
    std::fs::write(&ck, &bytes[..bytes.len() / 2]).expect("truncate");
    let out = run(&[
        "train",
        "--resume",
        "--quiet",
        "--run-dir",
        &b.display().to_string(),
        "--steps",
        "200",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("corrupt or truncated") && err.contains("checkpoint.prev.safetensors"),
        "{err}"
    );
    assert!(b.join("checkpoint.prev.safetensors").exists());
    for d in [a, b] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn bad_arguments_get_clear_errors() {
    let d = dir("bad");
    let ds = d.display().to_string();
    let cases: &[(&[&str], &str)] = &[
        (
            &["train", "--preset", "huge", "--run-dir", &ds],
            "choose auto, paper, small, tiny",
        ),
        (
            &["train", "--env", "atari", "--run-dir", &ds],
            "unknown environment; use crafter",
        ),
        (
            &["train", "--env", "atari:Tetris2", "--run-dir", &ds],
            "is not one of the 26 Atari 100k games: Alien, Amidar",
        ),
        (
            &[
                "train",
                "--preset",
                "tiny",
                "--set",
                "nope=1",
                "--run-dir",
                &ds,
            ],
            "unknown configuration key `nope`",
        ),
        (
            &[
                "train",
                "--preset",
                "tiny",
                "--set",
                "steps=many",
                "--run-dir",
                &ds,
            ],
            "--set steps=many: invalid type: string \"many\", expected u64 (`steps` takes: integer)",
        ),
        (
            &[
                "train",
                "--preset",
                "tiny",
                "--set",
                "steps",
                "--run-dir",
                &ds,
            ],
            "expected KEY=VALUE",
        ),
        (&["train", "--resume"], "--resume needs --run-dir"),
        (
            &[
                "train",
                "--preset",
                "tiny",
                "--set",
                "envs=0",
                "--run-dir",
                &ds,
            ],
            "at least 1",
        ),
        (&["eval"], "--run-dir DIR, --checkpoint FILE or --random"),
        (&["eval", "--random", "--greedy"], "cannot be used with"),
        (
            &["eval", "--checkpoint", "/nonexistent/ck.safetensors"],
            "cannot read checkpoint",
        ),
    ];
    for (args, want) in cases {
        let out = run(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    // A run directory that cannot be created (its parent is a file).
    let file = std::env::temp_dir().join(format!("emerald-not-a-dir-{}", std::process::id()));
    std::fs::write(&file, b"x").expect("file");
    if common::trainer_ready() {
        let sub = file.join("run").display().to_string();
        let out = run(&["train", "--preset", "tiny", "--run-dir", &sub]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("cannot create the run directory"),
            "{err}"
        );
    }
    let _ = std::fs::remove_file(file);
}

/// The random policy through `eval`: score within 3 standard errors of crafter.md §3.2's
/// 500-episode figure (1.57 %, the repository's 1.55 %), mean length near 166.
#[test]
fn eval_of_the_random_policy_matches_the_reference() {
    if common::textures().is_none() {
        return;
    }
    let json = std::env::temp_dir().join(format!("emerald-eval-{}.json", std::process::id()));
    let out = run(&[
        "eval",
        "--random",
        "--episodes",
        "500",
        "--seed",
        "1",
        "--json",
        &json.display().to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    let n = 500.0;
    let s = r["score"].as_f64().expect("score");
    // The score's SE by the delta method from the per-achievement binomial variances.
    let rates: Vec<f64> = r["success"]
        .as_object()
        .expect("rates")
        .values()
        .map(|v| v.as_f64().expect("rate"))
        .collect();
    let var: f64 = rates
        .iter()
        .map(|&p| {
            let d = (s + 1.0) / (22.0 * (1.0 + p));
            d * d * p * (100.0 - p) / n
        })
        .sum();
    let se = var.sqrt();
    eprintln!(
        "random policy: score {s:.3} % (SE {se:.3}), length {}",
        r["length_mean"]
    );
    assert!((s - 1.55).abs() <= 3.0 * se, "score {s} vs 1.55 ± 3·{se}");
    let len = r["length_mean"].as_f64().expect("length");
    assert!(
        (len - 167.0).abs() < 3.0 * 44.8 / n.sqrt() + 1.0,
        "mean length {len}"
    );
    // Every episode's return is in the file, and the summary is computed from them.
    let rets: Vec<f64> = r["returns"]
        .as_array()
        .expect("returns")
        .iter()
        .map(|v| v.as_f64().expect("return"))
        .collect();
    assert_eq!(rets.len(), 500);
    let mean = rets.iter().sum::<f64>() / n;
    let sd = r["return_sd"].as_f64().expect("sd");
    assert!((mean - r["return_mean"].as_f64().expect("mean")).abs() < 1e-9);
    assert!((r["return_se"].as_f64().expect("se") - sd / n.sqrt()).abs() < 1e-9);
    assert_eq!(r["policy"], "uniform random");
    assert_eq!(r["seed"], 1);
    let _ = std::fs::remove_file(json);
}

/// `train --preset tiny --steps STEPS --quiet --set S … --run-dir D`.
fn tiny_train(d: &Path, steps: u64, sets: &[&str]) -> Output {
    let mut args: Vec<String> = ["train", "--preset", "tiny", "--quiet", "--steps"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.push(steps.to_string());
    for s in sets {
        args.extend(["--set".to_string(), s.to_string()]);
    }
    args.extend(["--run-dir".to_string(), d.display().to_string()]);
    run(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// Periodic evaluation: every `eval_every` updates a line in evals.jsonl and a dream image.
#[test]
fn periodic_evaluation_writes_evals_and_dreams() {
    if !common::trainer_ready() {
        return;
    }
    let d = dir("evals");
    let out = tiny_train(&d, 64, &["eval_every=4", "eval_episodes=1"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Updates at 32, 36, …, 64 frames: 9, evaluated at 4 and 8.
    let evals = std::fs::read_to_string(d.join("evals.jsonl")).expect("evals.jsonl");
    let lines: Vec<serde_json::Value> = evals
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert_eq!(lines.len(), 2, "{evals}");
    assert_eq!(lines[1]["updates"], 8);
    assert_eq!(lines[1]["episodes"], 1);
    assert!(lines[1]["score"].as_f64().is_some_and(f64::is_finite));
    for u in [4, 8] {
        let png = d.join("dreams").join(format!("dream-{u:07}.png"));
        assert!(png.exists(), "{} missing", png.display());
    }
    // `eval --greedy` of the run: the policy's mode, named in the JSON, and the same
    // episodes on a second run (argmax of the same logits on the same seeds).
    let ds = d.display().to_string();
    let greedy = |name: &str| -> serde_json::Value {
        let json = d.join(name);
        let js = json.display().to_string();
        let out = run(&[
            "eval",
            "--run-dir",
            &ds,
            "--greedy",
            "--episodes",
            "2",
            "--json",
            &js,
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse")
    };
    let (a, b) = (greedy("g1.json"), greedy("g2.json"));
    assert!(
        a["policy"]
            .as_str()
            .is_some_and(|p| p.ends_with("(the policy's mode)")),
        "{a}"
    );
    assert_eq!(a["returns"], b["returns"]);
    assert_eq!(a["length_mean"], b["length_mean"]);
    let _ = std::fs::remove_dir_all(&d);
}

/// The guard: updates with non-finite losses or gradients are skipped and named; three in a
/// row stop the run with a checkpoint and an explanation. A learning rate of 1e30 makes the
/// world model's parameters explode after its first step, so every later loss is NaN.
#[test]
fn non_finite_updates_are_skipped_then_stop_the_run() {
    if !common::trainer_ready() {
        return;
    }
    let d = dir("nan");
    let out = tiny_train(&d, 96, &["agent.wm_lr=1e30"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("non-finite"), "{err}");
    assert!(err.contains("world-model gradient"), "{err}");
    assert!(err.contains("(3 in a row)"), "{err}");
    assert!(
        err.contains("training stopped: 3 updates in a row had non-finite losses or gradients"),
        "{err}"
    );
    assert!(d.join("checkpoint.safetensors").exists());
    let _ = std::fs::remove_dir_all(&d);
}

/// `agent.actor_wait`: a run whose actor waits for the world model is not stopped by its
/// unmeasured (NaN) actor figures, records them as null in metrics.jsonl while it waits,
/// and trains the actor after.
#[test]
fn a_waiting_actor_is_recorded_as_null_then_trains() {
    if !common::trainer_ready() {
        return;
    }
    let d = dir("actor-wait");
    let out = tiny_train(&d, 96, &["agent.actor_wait=3", "log_every=1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("non-finite"), "{err}");
    let metrics = std::fs::read_to_string(d.join("metrics.jsonl")).expect("metrics.jsonl");
    let rows: Vec<serde_json::Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert!(rows.len() >= 4, "{metrics}");
    for r in &rows {
        let u = r["updates"].as_u64().expect("updates");
        let waiting = u <= 3;
        assert_eq!(r["loss_actor"].is_null(), waiting, "update {u}: {r}");
        assert_eq!(r["entropy"].is_null(), waiting, "update {u}: {r}");
        assert!(
            r["loss_wm"].as_f64().is_some_and(f64::is_finite),
            "update {u}: {r}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// The kernel variants a run computes with are recorded in config.toml and the checkpoint;
/// `--resume` applies them, and says so when `EMERALD_KERNELS` overrides one.
/// A checkpoint whose bytes changed on disk is refused, never loaded: every truncation of the
/// header and a dense sample of those in the data, and 1 000 random single-bit flips (half
/// in the header, half in the data) all fail `verify` with a clear error and no panic; a
/// flipped bit in a run's checkpoint stops `--resume`, naming the previous checkpoint.
#[test]
fn corrupted_checkpoints_are_refused_never_loaded() {
    use emerald_wgpu::trainer::checkpoint::verify;
    use rand::{Rng, SeedableRng};
    if !common::trainer_ready() {
        return;
    }
    let d = dir("corrupt");
    let out = tiny_train(&d, 40, &["checkpoint_every=1"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ck = d.join("checkpoint.safetensors");
    let bytes = std::fs::read(&ck).expect("read");
    verify(&bytes).expect("the checkpoint as written verifies");
    let header_end = 8 + u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let refused = |b: &[u8], what: &str| {
        let r = std::panic::catch_unwind(|| verify(b));
        match r {
            Err(_) => panic!("verify panicked on {what}"),
            Ok(Ok(())) => panic!("{what} was accepted"),
            Ok(Err(e)) => assert!(
                e.to_string().contains("corrupt or truncated"),
                "{what}: unclear error {e}"
            ),
        }
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(15);
    let mut cuts: Vec<usize> = (0..header_end + 64).collect();
    cuts.extend((0..2_000).map(|_| rng.random_range(header_end..bytes.len())));
    cuts.extend(bytes.len() - 64..bytes.len());
    for &n in &cuts {
        refused(&bytes[..n], &format!("a truncation to {n} bytes"));
    }
    let mut flipped = bytes.clone();
    for i in 0..1_000 {
        let at = if i % 2 == 0 {
            rng.random_range(0..header_end)
        } else {
            rng.random_range(header_end..bytes.len())
        };
        let bit = 1u8 << rng.random_range(0..8);
        flipped[at] ^= bit;
        refused(&flipped, &format!("bit {bit:#04x} of byte {at} flipped"));
        flipped[at] ^= bit;
    }
    eprintln!(
        "{} truncations and 1 000 bit flips of a {}-byte checkpoint (header {header_end} bytes) refused",
        cuts.len(),
        bytes.len()
    );
    // End to end: one flipped bit in the data, and the run will not resume from it.
    assert!(d.join("checkpoint.prev.safetensors").exists());
    let mut b = bytes.clone();
    let at = (header_end + bytes.len()) / 2;
    b[at] ^= 0x10;
    std::fs::write(&ck, &b).expect("write");
    let out = run(&[
        "train",
        "--resume",
        "--quiet",
        "--run-dir",
        &d.display().to_string(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "resumed from a flipped checkpoint");
    assert!(
        err.contains("does not match its checksum") && err.contains("checkpoint.prev.safetensors"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn runs_record_their_kernel_variants_and_resume_with_them() {
    if !common::trainer_ready() {
        return;
    }
    let d = dir("kernels");
    let ds = d.display().to_string();
    let go = |args: &[&str], kernels: Option<&str>| {
        let mut c = Command::new(BIN);
        c.args(args)
            .env("EMERALD_TUNE", "off")
            .env_remove("EMERALD_KERNELS");
        if let Some(k) = kernels {
            c.env("EMERALD_KERNELS", k);
        }
        c.output().expect("run the binary")
    };
    let out = go(
        &[
            "train",
            "--preset",
            "tiny",
            "--steps",
            "40",
            "--quiet",
            "--set",
            "kernels=matmul=tiled,attention=wg64,conv=im2col",
            "--run-dir",
            &ds,
        ],
        None,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // What the setting names, every class spelled out; the families it does not name are
    // recorded too, as the adapter's rule decided them.
    let want = [
        "kernels = \"matmul.small=tiled,matmul.thin=tiled,matmul.large=tiled,matmul.big=tiled,\
         conv.all=im2col,maskgit.short=",
        ",maskgit.long=",
        ",mha.all=",
        ",attention.all=wg64\"",
    ];
    let has_all = |text: &str| want.iter().all(|w| text.contains(w));
    let cfg = std::fs::read_to_string(d.join("config.toml")).expect("config");
    assert!(has_all(&cfg), "{cfg}");
    let bytes = std::fs::read(d.join("checkpoint.safetensors")).expect("checkpoint");
    let (_, meta) = SafeTensors::read_metadata(&bytes).expect("parse");
    let recorded = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("config"))
        .cloned();
    assert!(recorded.is_some_and(|c| has_all(&c)));
    // Resumed with the recorded kernels: nothing to say.
    let out = go(
        &[
            "train",
            "--resume",
            "--steps",
            "44",
            "--quiet",
            "--run-dir",
            &ds,
        ],
        None,
    );
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("kernels:"), "{err}");
    // EMERALD_KERNELS wins over the record, and the user is told what that costs.
    let out = go(
        &[
            "train",
            "--resume",
            "--steps",
            "48",
            "--quiet",
            "--run-dir",
            &ds,
        ],
        Some("matmul=general"),
    );
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("the run recorded tiled, EMERALD_KERNELS forces general")
            && err.contains("bit for bit"),
        "{err}"
    );
}

/// A learning task through the binary (issue 24): a short `learn` run on `catch` logs the
/// diagnostics, its evaluation reports the task's optimal and random returns, the random
/// baseline runs on the task, and `plot --learning` draws one panel per run.
#[test]
fn a_learning_task_trains_evaluates_and_plots() {
    if !common::adapter_ready() {
        return;
    }
    let d = dir("catch");
    let dd = d.display().to_string();
    // Prefill 256 frames, then an update per step of 4 envs: 11 updates, an evaluation and
    // a dream at 5 and 10 (a dream of half a 9-step episode each way).
    let out = run(&[
        "train",
        "--env",
        "catch",
        "--seed",
        "3",
        "--steps",
        "300",
        "--quiet",
        "--set",
        "eval_every=5",
        "--set",
        "eval_episodes=2",
        "--run-dir",
        &dd,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("training `learn` on catch"), "{err}");
    assert!(!err.contains("no dream picture"), "{err}");
    for u in ["0000005", "0000010"] {
        assert!(
            d.join(format!("dreams/dream-{u}.png")).exists(),
            "dream at {u}: {err}"
        );
    }
    let evals = std::fs::read_to_string(d.join("evals.jsonl")).expect("evals");
    assert_eq!(evals.lines().count(), 2, "{evals}");
    let metrics = std::fs::read_to_string(d.join("metrics.jsonl")).expect("metrics");
    let last: serde_json::Value =
        serde_json::from_str(metrics.lines().last().expect("a line")).expect("json");
    for k in [
        "entropy_fraction",
        "advantage_mean",
        "advantage_sd",
        "return_scale",
        "critic_error",
        "reward_error",
    ] {
        assert!(last[k].as_f64().is_some_and(f64::is_finite), "{k}: {last}");
    }
    let frac = last["entropy_fraction"].as_f64().expect("fraction");
    assert!(frac > 0.0 && frac <= 1.0 + 1e-6, "{frac}");
    let episodes = std::fs::read_to_string(d.join("episodes.jsonl")).expect("episodes");
    let ep: serde_json::Value =
        serde_json::from_str(episodes.lines().last().expect("an episode")).expect("json");
    assert!(ep["updates"].as_u64().is_some(), "{ep}");
    assert!(
        [-1.0, 1.0].contains(&ep["return"].as_f64().expect("return")),
        "{ep}"
    );
    assert_eq!(ep["length"], 9, "{ep}");
    let json = d.join("eval.json");
    let out = run(&[
        "eval",
        "--run-dir",
        &dd,
        "--episodes",
        "6",
        "--json",
        &json.display().to_string(),
    ]);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        table.contains("env      catch") && table.contains("optimal  1"),
        "{table}"
    );
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("eval json")).expect("json");
    assert_eq!(
        (j["env"].as_str(), j["episodes"].as_u64()),
        (Some("catch"), Some(6))
    );
    assert!((j["random_expected"].as_f64().expect("random") + 0.6).abs() < 1e-9);
    let out = run(&["eval", "--random", "--env", "memory", "--episodes", "20"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("env      memory"));
    let pic = d.join("learning.png");
    let out = run(&[
        "plot",
        "--learning",
        "--run-dir",
        &dd,
        "--out",
        &pic.display().to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&pic).expect("png"),
    ))
    .read_info()
    .expect("a PNG");
    assert_eq!((r.info().width, r.info().height), (420, 26 + 280));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn head_init_prefill_starts_the_reward_head_at_the_replays_rewards() {
    if !common::adapter_ready() {
        return;
    }
    // One update after catch's 256 prefill frames (rewards: 0 on 8 steps of 9, ±1 on the
    // last): started from the prefill the reward head puts ~0.88 of its mass on the zero
    // bin; started at zero (the paper's) 1/255, and one Adam step of 2e-3 cannot move that.
    let bias_mass_at_zero = |init: &str| -> f64 {
        let d = dir(&format!("head-init-{init}"));
        let dd = d.display().to_string();
        let out = run(&[
            "train",
            "--env",
            "catch",
            "--steps",
            "260",
            "--quiet",
            "--set",
            &format!("head_init={init}"),
            "--run-dir",
            &dd,
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let (_, bytes) = common::checkpoint_tensors(&d.join("checkpoint.safetensors"))
            .into_iter()
            .find(|(n, _)| n == "wm/reward.out.bias")
            .expect("the reward head's bias in the checkpoint");
        let logits: Vec<f64> = bytemuck::pod_collect_to_vec::<u8, f32>(&bytes)
            .into_iter()
            .map(f64::from)
            .collect();
        assert_eq!(logits.len(), 255);
        let z: f64 = logits.iter().map(|l| l.exp()).sum();
        logits[127].exp() / z
    };
    let prefill = bias_mass_at_zero("prefill");
    assert!((0.8..0.95).contains(&prefill), "prefill: {prefill}");
    let zero = bias_mass_at_zero("zero");
    assert!(zero < 0.01, "zero: {zero}");
}
