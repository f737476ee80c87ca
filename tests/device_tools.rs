//! The commands that check and measure an adapter (issue 13), through the binary: `selftest`
//! passes here and fails naming the family when a kernel is broken; the autotune cache is
//! written, reused, and ignored when the driver changes; forced variants are checked against
//! the adapter; `bench --quick` writes its figures; `tools/gpu-check.sh --quick` runs end to
//! end.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_emerald-wgpu");

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("emerald-devtools-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// The binary with `args` and `envs`: selection by rule (`EMERALD_TUNE=off`) and no
/// forced kernels unless given, and its own autotune cache in `cache`.
fn run(args: &[&str], envs: &[(&str, &str)], cache: &Path) -> Output {
    let mut c = Command::new(BIN);
    c.args(args)
        .env("EMERALD_CACHE_DIR", cache)
        .env("EMERALD_TUNE", "off")
        .env_remove("EMERALD_KERNELS")
        .env_remove("EMERALD_SHADERS_DIR");
    for (k, v) in envs {
        c.env(k, v);
    }
    let out = c.output().expect("run the binary");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "the binary panicked: {err}");
    out
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn selftest_passes_on_this_adapter_and_writes_json() {
    if !common::adapter_ready() {
        return;
    }
    let d = tmp("selftest");
    let json = d.join("selftest.json");
    let out = run(
        &["selftest", "--json", &json.display().to_string()],
        &[],
        &d,
    );
    let (so, se) = text(&out);
    assert!(out.status.success(), "{so}\n{se}");
    assert!(so.contains("all within tolerance"), "{so}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    let fams = v["families"].as_array().expect("families");
    // Every family, and every variant of the variant families that lavapipe can run.
    for name in [
        "elementwise",
        "matmul:general",
        "matmul:fast",
        "matmul:tiled",
        "matmul:tiled_vec4",
        "attention:wg256",
        "attention:wg64",
        "matmul:shuffle",
        "conv2d:im2col",
        "conv2d:implicit",
        "random",
    ] {
        let f = fams
            .iter()
            .find(|f| f["family"] == name)
            .unwrap_or_else(|| panic!("{name} missing: {v}"));
        assert!(f["failure"].is_null(), "{f}");
        assert!(f["comparisons"].as_u64().is_some_and(|n| n > 0), "{f}");
    }
}

#[test]
fn selftest_fails_naming_the_family_when_a_kernel_is_broken() {
    if !common::adapter_ready() {
        return;
    }
    let d = tmp("broken");
    // The tiled matmul's store scaled by 1.001: a 0.1 % error, far above its tolerance.
    let src = emerald_wgpu::engine::kernels::SHADERS
        .iter()
        .find(|(n, _)| *n == "matmul")
        .expect("matmul source")
        .1;
    let store = "c[cb + r * p.n + cc] = acc[i][j];";
    assert_eq!(src.matches(store).count(), 1, "the tiled kernel's store");
    std::fs::write(
        d.join("matmul.wgsl"),
        src.replace(store, "c[cb + r * p.n + cc] = acc[i][j] * 1.001;"),
    )
    .expect("write the broken kernel");
    let dir = d.display().to_string();
    let out = run(
        &["selftest", "--only", "matmul", "--only", "softmax"],
        &[("EMERALD_SHADERS_DIR", &dir)],
        &d,
    );
    let (so, se) = text(&out);
    assert!(!out.status.success(), "a broken kernel must fail: {so}");
    assert!(
        se.contains("from") && se.contains("EMERALD_SHADERS_DIR"),
        "{se}"
    );
    let line = |fam: &str| {
        so.lines()
            .find(|l| l.starts_with(&format!("{fam} ")))
            .unwrap_or_else(|| panic!("no line for {fam}: {so}"))
            .to_string()
    };
    // tiled_vec4 runs the tiled kernel where vec4 loads do not fit (K % 4 ≠ 0): it fails too.
    for bad in ["matmul:tiled", "matmul:tiled_vec4"] {
        assert!(line(bad).contains("FAIL"), "{bad}: {so}");
    }
    for ok in ["matmul:general", "matmul:fast", "softmax"] {
        assert!(line(ok).contains(" ok "), "{ok}: {so}");
    }
    assert!(
        so.contains("FAILED: matmul:tiled, matmul:tiled_vec4"),
        "{so}"
    );
    assert!(
        se.contains("matmul:tiled"),
        "the error names the family: {se}"
    );
}

#[test]
fn autotune_cache_is_written_reused_and_ignored_when_the_driver_changes() {
    if !common::adapter_ready() {
        return;
    }
    let d = tmp("tune");
    let on = [("EMERALD_TUNE", "on")];
    let first = run(&["kernels"], &on, &d);
    let (so, se) = text(&first);
    assert!(first.status.success(), "{so}\n{se}");
    assert!(
        se.contains("tuning `matmul`") && se.contains("tuning `attention`"),
        "{se}"
    );
    assert!(
        so.contains("matmul.large = ") && so.contains("(tuned)"),
        "{so}"
    );
    let file = d.join("kernels.json");
    let cache: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).expect("cache written"))
            .expect("json");
    let entries = cache["entries"].as_array().expect("entries");
    assert_eq!(entries.len(), 1, "{cache}");
    assert!(
        entries[0]["timings"]
            .as_array()
            .is_some_and(|t| !t.is_empty())
    );
    // Reused: no tuning, the same choice.
    let again = run(&["kernels"], &on, &d);
    let (so2, se2) = text(&again);
    assert!(again.status.success(), "{se2}");
    assert!(!se2.contains("tuning"), "the cache must be reused: {se2}");
    let chosen = |s: &str| {
        s.lines()
            .find(|l| l.starts_with("kernels = "))
            .map(str::to_string)
    };
    assert_eq!(chosen(&so), chosen(&so2));
    // The entry of another driver version is not this adapter's: tuned again.
    let mut edited = cache.clone();
    edited["entries"][0]["key"]["driver_info"] = serde_json::json!("some other driver 0.0");
    std::fs::write(&file, edited.to_string()).expect("edit cache");
    let third = run(&["kernels"], &on, &d);
    let (_, se3) = text(&third);
    assert!(third.status.success(), "{se3}");
    assert!(
        se3.contains("tuning `matmul`"),
        "a changed driver must retune: {se3}"
    );
    let cache3: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).expect("cache")).expect("json");
    assert_eq!(
        cache3["entries"].as_array().map(Vec::len),
        Some(2),
        "{cache3}"
    );
    // By rule (what tests and CI use): no tuning at all.
    let rule = run(&["kernels"], &[("EMERALD_TUNE", "off")], &tmp("rule"));
    let (so4, se4) = text(&rule);
    assert!(
        !se4.contains("tuning") && so4.contains("(rule)"),
        "{so4}{se4}"
    );
}

#[test]
fn forced_variants_are_checked_by_name_and_against_the_adapter() {
    if !common::adapter_ready() {
        return;
    }
    let d = tmp("forced");
    let out = run(
        &["kernels"],
        &[("EMERALD_KERNELS", "matmul=tiled,attention=wg64")],
        &d,
    );
    let (so, se) = text(&out);
    assert!(out.status.success(), "{se}");
    assert!(so.contains("matmul.large = tiled (forced)"), "{so}");
    assert!(so.contains("attention.all = wg64 (forced)"), "{so}");
    let bad = run(&["info"], &[("EMERALD_KERNELS", "matmul=fastest")], &d);
    let (_, se) = text(&bad);
    assert!(!bad.status.success());
    assert!(
        se.contains("EMERALD_KERNELS") && se.contains("general, fast, tiled"),
        "{se}"
    );
    let bad = run(&["info"], &[("EMERALD_TUNE", "sometimes")], &d);
    assert!(!bad.status.success());
    assert!(text(&bad).1.contains("choose auto"), "{}", text(&bad).1);
}

#[test]
fn bench_quick_measures_and_writes_json() {
    if !common::adapter_ready() {
        return;
    }
    let d = tmp("bench");
    let json = d.join("bench.json");
    let out = run(
        &[
            "bench",
            "matmul",
            "dispatch",
            "imagination",
            "--quick",
            "--json",
            &json.display().to_string(),
        ],
        &[],
        &d,
    );
    let (so, se) = text(&out);
    assert!(out.status.success(), "{so}\n{se}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    assert!(v["adapter"].as_str().is_some_and(|a| !a.is_empty()), "{v}");
    assert!(
        v["kernels"]
            .as_str()
            .is_some_and(|k| k.contains("matmul.large=")),
        "{v}"
    );
    let figs = v["figures"].as_array().expect("figures");
    for (bench, unit) in [
        ("matmul", "GFLOP/s"),
        ("dispatch", "µs/dispatch"),
        ("imagination", "imagined frames/s"),
    ] {
        let f = figs
            .iter()
            .find(|f| f["bench"] == bench)
            .unwrap_or_else(|| panic!("{bench}: {v}"));
        assert_eq!(f["unit"], unit);
        let x = f["value"].as_f64().expect("value");
        assert!(x.is_finite() && x > 0.0, "{f}");
        assert!(f["best"].as_f64() >= Some(0.0) && f["iterations"].as_u64() >= Some(1));
        assert!(f["dispatches"].as_u64() >= Some(1), "{f}");
    }
    // The dispatch chain records exactly its 100 ops; imagination reports its count per
    // imagined step too (the tiny preset's horizon).
    let fig = |bench: &str| figs.iter().find(|f| f["bench"] == bench).expect(bench);
    assert_eq!(fig("dispatch")["dispatches"], 100, "{v}");
    let img = fig("imagination");
    let h = emerald_wgpu::trainer::TrainConfig::preset("tiny")
        .expect("tiny")
        .agent
        .horizon as f64;
    let per = img["dispatches_per_step"].as_f64().expect("per step");
    assert!(
        (per * h - img["dispatches"].as_f64().expect("dispatches")).abs() < 1e-6,
        "{img}"
    );
    assert!(
        se.contains("dispatches") || so.contains("dispatches"),
        "{so}"
    );
    let bad = run(&["bench", "matmull"], &[], &d);
    assert!(!bad.status.success());
    assert!(
        text(&bad)
            .1
            .contains("choose one or more of matmul, dispatch")
    );
}

#[test]
fn gpu_check_quick_runs_end_to_end() {
    if !common::adapter_ready() || common::textures().is_none() {
        return;
    }
    let tex = emerald_wgpu::envs::crafter::assets::find_assets(None).expect("textures");
    let d = tmp("gpu-check");
    let out_dir = d.join("out");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/gpu-check.sh");
    let out = Command::new("bash")
        .arg(&script)
        .arg(&out_dir)
        .arg("--quick")
        .env("EMERALD_BIN", BIN)
        .env("CRAFTER_ASSETS", &tex)
        .env("TRAIN_S", "8")
        .env("COLD_S", "8")
        .env("EMERALD_TUNE", "off")
        .env_remove("EMERALD_KERNELS")
        .output()
        .expect("run gpu-check.sh");
    let (so, se) = text(&out);
    assert!(out.status.success(), "{so}\n{se}");
    let summary = std::fs::read_to_string(out_dir.join("summary.txt")).expect("summary");
    for step in ["info", "tune", "selftest", "bench", "train", "train-cold"] {
        assert!(
            summary.contains(&format!("{step} rc=0 ")),
            "{step} did not pass: {summary}"
        );
    }
    assert!(summary.contains("every step passed"), "{summary}");
    for f in [
        "selftest.json",
        "bench.json",
        "train-metrics.jsonl",
        "train-config.toml",
        "tune.txt",
    ] {
        assert!(out_dir.join(f).is_file(), "{f} missing: {summary}");
    }
    let tune = std::fs::read_to_string(out_dir.join("tune.txt")).expect("tune.txt");
    assert!(tune.contains("tuned in"), "{tune}");
    let cfg = std::fs::read_to_string(out_dir.join("train-config.toml")).expect("config");
    assert!(cfg.contains("kernels = \"matmul.small="), "{cfg}");
}
